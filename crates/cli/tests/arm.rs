//! `edf eval --arm`: the pick planned for the Panda on a tiny untrained run (one episode, three
//! samples, two Langevin steps per schedule piece): the labels of what the arm cannot reach, the
//! plan in the report, the refusals.

use std::path::Path;

mod common;
use common::tiny_run;

use edf_cli::eval::arm::ArmPlanner;
use edf_cli::eval::report::{REPORT_JSON, Report};
use edf_cli::eval::{EvalArgs, run};
use edf_sim::eval::ArmFailure;

fn quick(run: &Path, out: &Path, planner: ArmPlanner, base: [f64; 3]) -> EvalArgs {
    EvalArgs {
        record_every: 2,
        no_mcap: true,
        no_png: true,
        arm: Some(planner),
        arm_base: base,
        ..common::quick_eval(run, out)
    }
}

fn report(out: &Path) -> Report {
    serde_json::from_slice(&std::fs::read(out.join(REPORT_JSON)).unwrap()).unwrap()
}

#[test]
fn arm_mode_plans_picks_and_labels_what_the_arm_cannot_reach() {
    let tmp = tempfile::tempdir().unwrap();
    let run_dir = tmp.path().join("run");
    tiny_run(&run_dir);

    // Ten metres away nothing is reachable: the decoupled planner has no IK solution.
    let far = tmp.path().join("far");
    run(&quick(
        &run_dir,
        &far,
        ArmPlanner::Decoupled,
        [10.0, 0.0, 0.0],
    ))
    .unwrap();
    let r = report(&far);
    assert_eq!(
        r.settings.arm.as_deref(),
        Some("decoupled base 10,0,0 through the pick")
    );
    let ep = &r.episodes[0][0];
    assert_eq!(ep.result.failure.as_deref(), Some("ik_infeasible"));
    let account = ep.result.failure_account.as_deref().unwrap_or_default();
    assert!(
        account.contains("decoupled planning found no trajectory"),
        "{account}"
    );
    assert!(!ep.result.pick_success && ep.steps.is_empty());
    // The arm leaving at the pre-grasp is recorded as the settings of older reports were.
    let far_pre = tmp.path().join("far-pregrasp");
    run(&EvalArgs {
        arm_through: edf_cli::eval::arm::ArmThrough::Pregrasp,
        ..quick(&run_dir, &far_pre, ArmPlanner::Decoupled, [10.0, 0.0, 0.0])
    })
    .unwrap();
    assert_eq!(
        report(&far_pre).settings.arm.as_deref(),
        Some("decoupled base 10,0,0")
    );

    // Beside the table, each planner either executes a planned grasp (recorded with its
    // trajectory, starting at the ready pose) or names why not.
    for planner in [ArmPlanner::Decoupled, ArmPlanner::Joint] {
        let out = tmp.path().join(planner.name());
        run(&quick(&run_dir, &out, planner, [-0.6, 0.0, 0.0])).unwrap();
        let r = report(&out);
        let ep = &r.episodes[0][0];
        match ep.steps.first() {
            Some(step) => {
                let arm = step
                    .pick
                    .arm
                    .as_ref()
                    .expect("an arm-mode pick records its plan");
                assert_eq!(arm.planner, planner.name());
                assert_eq!(
                    arm.waypoints.first().unwrap().as_slice(),
                    edf_motion::PANDA_READY
                );
                assert!(arm.min_clearance_m >= 0.0 && arm.energy.is_finite());
                // The evaluator measured the executed motion against the true scene.
                let true_clearance = step
                    .outcome
                    .arm_clearance
                    .expect("an arm-mode pick records its true clearance");
                assert!(true_clearance >= 0.0, "{true_clearance}");
                // ... and simulated it: the arm reached the pre-grasp it was sent to.
                let tracking = step
                    .outcome
                    .arm_tracking
                    .expect("an arm-mode pick records the simulated arm's tracking");
                assert!(
                    tracking.end_position < 1e-3 && tracking.duration > 3.0,
                    "{tracking:?}"
                );
                // It stayed and followed the hand through the pick (the default).
                let lag = tracking
                    .pick_max_position
                    .expect("the arm carried the hand through the pick");
                assert!(lag < edf_sim::eval::ARM_FOLLOW_TOLERANCE.0, "{tracking:?}");
                let arm_panda = edf_motion::Arm::panda()
                    .with_base(edf_cli::eval::arm::base_pose([-0.6, 0.0, 0.0]));
                let tcp = arm_panda.tcp(arm.waypoints.last().unwrap()).to_vec7();
                let chosen = step.pick.chosen;
                let d: f64 = (4..7)
                    .map(|i| (tcp[i] - chosen[i]).powi(2))
                    .sum::<f64>()
                    .sqrt();
                assert!(
                    d < 1e-6,
                    "the executed pose is the trajectory's end ({d} m apart)"
                );
            }
            None => {
                let f = ep.result.failure.as_deref().unwrap();
                assert!(ArmFailure::ALL.iter().any(|a| a.label() == f), "{f}");
            }
        }
    }

    // A trust region keeps the joint planner's grasp near the sample it started from.
    let out = tmp.path().join("joint-trust");
    run(&EvalArgs {
        arm_trust_mm: Some(10.0),
        ..quick(&run_dir, &out, ArmPlanner::Joint, [-0.6, 0.0, 0.0])
    })
    .unwrap();
    let r = report(&out);
    assert_eq!(
        r.settings.arm.as_deref(),
        Some("joint base -0.6,0,0 trust 10 mm through the pick")
    );
    if let Some(step) = r.episodes[0][0].steps.first() {
        let arm = step.pick.arm.as_ref().unwrap();
        let start = step.pick.samples[step.pick.kept[arm.candidate].0];
        let moved: f64 = (4..7)
            .map(|i| (start[i] - step.pick.chosen[i]).powi(2))
            .sum::<f64>()
            .sqrt();
        assert!(moved < 0.0105, "the grasp moved {moved} m from its sample");
    }

    // Refused: the arm with the oracle or the scripted pick (it plans a trained policy's
    // picks), and a trust region without the joint planner.
    type Change = Box<dyn Fn(EvalArgs) -> EvalArgs>;
    let refusals: [(&str, Change, ArmPlanner, &str); 4] = [
        (
            "through",
            Box::new(|a| EvalArgs {
                arm: None,
                arm_through: edf_cli::eval::arm::ArmThrough::Pregrasp,
                ..a
            }),
            ArmPlanner::Decoupled,
            "--arm-through",
        ),
        (
            "oracle",
            Box::new(|a| EvalArgs {
                policy: edf_cli::eval::policies::PolicyKind::Oracle,
                ..a
            }),
            ArmPlanner::Joint,
            "--arm",
        ),
        (
            "scripted",
            Box::new(|a| EvalArgs {
                scripted_pick: true,
                ..a
            }),
            ArmPlanner::Joint,
            "--scripted-pick",
        ),
        (
            "trust",
            Box::new(|a| EvalArgs {
                arm_trust_mm: Some(10.0),
                ..a
            }),
            ArmPlanner::Decoupled,
            "--arm joint",
        ),
    ];
    for (dir, with, planner, expect) in refusals {
        let args = with(quick(
            &run_dir,
            &tmp.path().join(dir),
            planner,
            [-0.6, 0.0, 0.0],
        ));
        let e = run(&args).unwrap_err();
        assert!(format!("{e:#}").contains(expect), "{dir}: {e:#}");
    }
}
