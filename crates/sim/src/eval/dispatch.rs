//! A contact dispatcher that drops phantom convex–convex contacts.
//!
//! Parry 0.31's persistent convex–convex manifold (`contact_manifold_pfm_pfm`) starts GJK from
//! the manifold's cached normal. From a cached *separating* direction, GJK sometimes reports an
//! intersection for shapes that are millimetres apart, and EPA then returns a deep contact that
//! does not exist. Once made, such a manifold is kept by the coherence update (it only checks
//! that the relative pose barely moved). Seen in this evaluator: a bowl resting on its dish
//! carried 3–25 mm "penetrations" into dish rim staves it was 4–16 mm away from (a fresh query
//! of the same pair at the same poses finds nothing), and the solver pushed it out of them: the
//! bowl hopped and rocked on the dish until the settle test failed, and a finger pad 7 mm away
//! from a bowl wall reported a 6 mm contact.
//!
//! [`GuardedDispatcher`] runs parry's own dispatch, then recomputes any convex–convex manifold
//! deeper than a guard depth from scratch (no cached direction, no kept points). If the fresh
//! manifold is shallower by more than half the guard depth, it replaces the cached one. Real deep
//! contacts (fingers squeezing a wall, the gripper inside the table) come out the same both ways
//! and are kept with their warm-start data. Composite shapes go through parry's composite
//! routines with this dispatcher, so their sub-shape pairs are guarded too.

use parry3d::math::{Pose, Real, Vector};
use parry3d::query::details::{
    NormalConstraints, contact_manifolds_composite_shape_composite_shape,
    contact_manifolds_composite_shape_shape,
};
use parry3d::query::{
    ClosestPoints, Contact, ContactManifold, ContactManifoldsWorkspace, DefaultQueryDispatcher,
    NonlinearRigidMotion, PersistentQueryDispatcher, QueryDispatcher, ShapeCastHit,
    ShapeCastOptions, ShapeDistance, ShapeIntersection, Unsupported,
};
use parry3d::shape::{Shape, ShapeType};
use rapier3d::geometry::{ContactData, ContactManifoldData};

/// Parry's dispatcher with a check of deep convex–convex contacts (see the module docs).
#[derive(Debug, Clone, Copy)]
pub(crate) struct GuardedDispatcher {
    /// Manifolds with a point deeper than this are recomputed from scratch (m).
    pub guard_depth: Real,
}

impl GuardedDispatcher {
    /// Replaces `manifold`'s points by a fresh computation when that is shallower by more than
    /// half the guard depth. Returns whether it did.
    #[allow(clippy::too_many_arguments)]
    fn check(
        &self,
        pos12: &Pose,
        g1: &dyn Shape,
        g2: &dyn Shape,
        nc1: Option<&dyn NormalConstraints>,
        nc2: Option<&dyn NormalConstraints>,
        prediction: Real,
        manifold: &mut ContactManifold<ContactManifoldData, ContactData>,
    ) -> Result<bool, Unsupported> {
        let cached = deepest(manifold);
        if cached >= -self.guard_depth {
            return Ok(false);
        }
        let mut fresh = ContactManifold::<ContactManifoldData, ContactData>::new();
        DefaultQueryDispatcher
            .contact_manifold_convex_convex(pos12, g1, g2, nc1, nc2, prediction, &mut fresh)?;
        if deepest(&fresh) <= cached + 0.5 * self.guard_depth {
            return Ok(false);
        }
        // The fresh points carry no warm-start impulse: the cached ones pushed on a phantom.
        manifold.points = fresh.points;
        manifold.local_n1 = fresh.local_n1;
        manifold.local_n2 = fresh.local_n2;
        Ok(true)
    }
}

/// The smallest signed distance of a manifold's points (`+∞` when it has none).
fn deepest(m: &ContactManifold<ContactManifoldData, ContactData>) -> Real {
    m.points
        .iter()
        .map(|p| p.dist)
        .fold(Real::INFINITY, Real::min)
}

impl QueryDispatcher for GuardedDispatcher {
    fn intersection_test(
        &self,
        pos12: &Pose,
        g1: &dyn Shape,
        g2: &dyn Shape,
    ) -> Result<ShapeIntersection, Unsupported> {
        DefaultQueryDispatcher.intersection_test(pos12, g1, g2)
    }

    fn distance(
        &self,
        pos12: &Pose,
        g1: &dyn Shape,
        g2: &dyn Shape,
    ) -> Result<ShapeDistance, Unsupported> {
        DefaultQueryDispatcher.distance(pos12, g1, g2)
    }

    fn contact(
        &self,
        pos12: &Pose,
        g1: &dyn Shape,
        g2: &dyn Shape,
        prediction: Real,
    ) -> Result<Option<Contact>, Unsupported> {
        DefaultQueryDispatcher.contact(pos12, g1, g2, prediction)
    }

    fn closest_points(
        &self,
        pos12: &Pose,
        g1: &dyn Shape,
        g2: &dyn Shape,
        max_dist: Real,
    ) -> Result<ClosestPoints, Unsupported> {
        DefaultQueryDispatcher.closest_points(pos12, g1, g2, max_dist)
    }

    fn cast_shapes(
        &self,
        pos12: &Pose,
        local_vel12: Vector,
        g1: &dyn Shape,
        g2: &dyn Shape,
        options: ShapeCastOptions,
    ) -> Result<Option<ShapeCastHit>, Unsupported> {
        DefaultQueryDispatcher.cast_shapes(pos12, local_vel12, g1, g2, options)
    }

    fn cast_shapes_nonlinear(
        &self,
        motion1: &NonlinearRigidMotion,
        g1: &dyn Shape,
        motion2: &NonlinearRigidMotion,
        g2: &dyn Shape,
        start_time: Real,
        end_time: Real,
        stop_at_penetration: bool,
    ) -> Result<Option<ShapeCastHit>, Unsupported> {
        DefaultQueryDispatcher.cast_shapes_nonlinear(
            motion1,
            g1,
            motion2,
            g2,
            start_time,
            end_time,
            stop_at_penetration,
        )
    }
}

impl PersistentQueryDispatcher<ContactManifoldData, ContactData> for GuardedDispatcher {
    fn contact_manifolds(
        &self,
        pos12: &Pose,
        g1: &dyn Shape,
        g2: &dyn Shape,
        prediction: Real,
        manifolds: &mut Vec<ContactManifold<ContactManifoldData, ContactData>>,
        workspace: &mut Option<ContactManifoldsWorkspace>,
    ) -> Result<(), Unsupported> {
        let special = |t: ShapeType| {
            matches!(
                t,
                ShapeType::TriMesh | ShapeType::HeightField | ShapeType::Voxels
            )
        };
        if special(g1.shape_type()) || special(g2.shape_type()) {
            // Not used by the scenes; parry's own routines, unguarded.
            return DefaultQueryDispatcher
                .contact_manifolds(pos12, g1, g2, prediction, manifolds, workspace);
        }
        match (g1.as_composite_shape(), g2.as_composite_shape()) {
            (Some(c1), Some(c2)) => contact_manifolds_composite_shape_composite_shape(
                self, pos12, c1, c2, prediction, manifolds, workspace,
            ),
            (Some(c1), None) => contact_manifolds_composite_shape_shape(
                self, pos12, c1, g2, prediction, manifolds, workspace, false,
            ),
            (None, Some(c2)) => contact_manifolds_composite_shape_shape(
                self,
                &pos12.inverse(),
                c2,
                g1,
                prediction,
                manifolds,
                workspace,
                true,
            ),
            (None, None) => {
                if manifolds.is_empty() {
                    manifolds.push(ContactManifold::new());
                }
                return self.contact_manifold_convex_convex(
                    pos12,
                    g1,
                    g2,
                    None,
                    None,
                    prediction,
                    &mut manifolds[0],
                );
            }
        }
        Ok(())
    }

    fn contact_manifold_convex_convex(
        &self,
        pos12: &Pose,
        g1: &dyn Shape,
        g2: &dyn Shape,
        normal_constraints1: Option<&dyn NormalConstraints>,
        normal_constraints2: Option<&dyn NormalConstraints>,
        prediction: Real,
        manifold: &mut ContactManifold<ContactManifoldData, ContactData>,
    ) -> Result<(), Unsupported> {
        DefaultQueryDispatcher.contact_manifold_convex_convex(
            pos12,
            g1,
            g2,
            normal_constraints1,
            normal_constraints2,
            prediction,
            manifold,
        )?;
        if self.guard_depth > 0.0 {
            self.check(
                pos12,
                g1,
                g2,
                normal_constraints1,
                normal_constraints2,
                prediction,
                manifold,
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use parry3d::math::{Rotation, Vector};
    use parry3d::shape::SharedShape;

    /// A wall stave of the bowl of calibration episode 70 (unseen instances, step 1) and a rim
    /// stave of its dish, 15 mm apart, as the narrow phase saw them after the release (recorded
    /// from the evaluator, bowl frame), with the separating direction parry had cached from the
    /// step before.
    fn recorded_pair() -> (SharedShape, SharedShape, Pose, Vector) {
        let v = |x: f32, y: f32, z: f32| Vector::new(x, y, z);
        let bowl = SharedShape::convex_hull(&[
            v(0.037750456, 0.037750456, 0.006),
            v(0.049166545, 0.049166545, 0.0104096485),
            v(0.036540497, 0.036540497, 0.012026447),
            v(0.046903983, 0.046903983, 0.015821295),
            v(0.0204304, 0.049323346, 0.006),
            v(0.026608743, 0.06423919, 0.0104096485),
            v(0.019775575, 0.047742464, 0.012026447),
            v(0.025384253, 0.061283007, 0.015821295),
        ])
        .expect("bowl stave");
        let dish = SharedShape::convex_hull(&[
            v(-0.01838725, 0.06862215, 0.0),
            v(-0.022348769, 0.08340674, 0.009382352),
            v(-0.01838725, 0.06862215, 0.006),
            v(-0.022348769, 0.08340674, 0.015382352),
            v(-0.03552144, 0.06152494, 0.0),
            v(-0.043174505, 0.074780434, 0.009382352),
            v(-0.03552144, 0.06152494, 0.006),
            v(-0.043174505, 0.074780434, 0.015382352),
        ])
        .expect("dish stave");
        let pos12 = Pose::from_parts(
            v(-0.006189794, -0.0071218843, -0.007646959),
            Rotation::from_xyzw(-0.019053994, -0.00054343557, -0.5827675, 0.81241536),
        );
        (bowl, dish, pos12, v(0.24852045, 0.29194185, -0.92358404))
    }

    /// The recorded pair's manifold by `d`, starting from an empty manifold with or without the
    /// cached direction.
    fn manifold(
        d: &dyn PersistentQueryDispatcher<ContactManifoldData, ContactData>,
        cached: bool,
    ) -> ContactManifold<ContactManifoldData, ContactData> {
        let (bowl, dish, pos12, n) = recorded_pair();
        let mut m = ContactManifold::new();
        if cached {
            m.local_n1 = n;
        }
        d.contact_manifold_convex_convex(
            &pos12,
            bowl.as_ref(),
            dish.as_ref(),
            None,
            None,
            0.002,
            &mut m,
        )
        .expect("supported");
        m
    }

    #[test]
    fn the_recorded_pair_is_apart() {
        let (bowl, dish, pos12, _) = recorded_pair();
        let d = DefaultQueryDispatcher
            .distance(&pos12, bowl.as_ref(), dish.as_ref())
            .expect("supported");
        assert!(d.distance > 0.01, "{}", d.distance);
        // Parry's own manifold from scratch sees nothing either.
        assert!(manifold(&DefaultQueryDispatcher, false).points.is_empty());
    }

    #[test]
    fn a_cached_direction_makes_parry_report_a_phantom_contact_and_the_guard_drops_it() {
        // Without the guard: a 25 mm penetration of shapes 15 mm apart. If parry is fixed, this
        // assertion fails and the guard can go (its cost: docs/PERFORMANCE.md).
        let phantom = manifold(&DefaultQueryDispatcher, true);
        assert!(deepest(&phantom) < -0.02, "{}", deepest(&phantom));
        let guarded = manifold(&GuardedDispatcher { guard_depth: 0.001 }, true);
        assert!(guarded.points.is_empty(), "{:?}", guarded.points.len());
        // Off, the guard changes nothing.
        let off = manifold(&GuardedDispatcher { guard_depth: 0.0 }, true);
        assert_eq!(deepest(&off), deepest(&phantom));
    }

    #[test]
    fn real_deep_contacts_are_kept_with_their_impulses() {
        // Two boxes 3 mm into each other: the guard recomputes the manifold, finds the same
        // depth, and keeps the points (and their warm-start data).
        let a = SharedShape::cuboid(0.02, 0.02, 0.02);
        let pos12 = Pose::from_translation(Vector::new(0.0, 0.0, 0.037));
        let g = GuardedDispatcher { guard_depth: 0.001 };
        let mut m = ContactManifold::<ContactManifoldData, ContactData>::new();
        g.contact_manifold_convex_convex(&pos12, a.as_ref(), a.as_ref(), None, None, 0.002, &mut m)
            .expect("supported");
        assert!((deepest(&m) + 0.003).abs() < 1e-4, "{}", deepest(&m));
        for p in &mut m.points {
            p.data.impulse = 1.5;
        }
        g.contact_manifold_convex_convex(&pos12, a.as_ref(), a.as_ref(), None, None, 0.002, &mut m)
            .expect("supported");
        assert!((deepest(&m) + 0.003).abs() < 1e-4, "{}", deepest(&m));
        assert!(m.points.iter().all(|p| p.data.impulse == 1.5));
    }
}
