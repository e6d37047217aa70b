//! Segmentation by label: the "with segmentation" variant sees only the target object's points.

use crate::error::{Result, Se3DifError};

/// The points whose label is in `keep`, in their original order.
pub fn select_by_label(points: &[[f32; 3]], labels: &[u32], keep: &[u32]) -> Result<Vec<[f32; 3]>> {
    if points.len() != labels.len() {
        return Err(Se3DifError::Input(format!(
            "{} points but {} labels",
            points.len(),
            labels.len()
        )));
    }
    let out: Vec<[f32; 3]> = points
        .iter()
        .zip(labels)
        .filter(|(_, l)| keep.contains(l))
        .map(|(p, _)| *p)
        .collect();
    if out.is_empty() {
        return Err(Se3DifError::Input(format!(
            "no point carries a label in {keep:?}"
        )));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_only_the_target_object_among_distractors() {
        // Table (0), target mug (7), two distractors (3, 9), interleaved.
        let mut pts = Vec::new();
        let mut labels = Vec::new();
        for i in 0..40u32 {
            let l = [0, 7, 3, 9][(i % 4) as usize];
            pts.push([i as f32, l as f32, 0.0]);
            labels.push(l);
        }
        let mug = select_by_label(&pts, &labels, &[7]).unwrap();
        assert_eq!(mug.len(), 10);
        assert!(mug.iter().all(|p| p[1] == 7.0));
        // Original order is kept.
        assert!(mug.windows(2).all(|w| w[0][0] < w[1][0]));
        let two = select_by_label(&pts, &labels, &[7, 9]).unwrap();
        assert_eq!(two.len(), 20);
        assert!(select_by_label(&pts, &labels, &[5]).is_err());
        assert!(select_by_label(&pts, &labels[1..], &[7]).is_err());
    }
}
