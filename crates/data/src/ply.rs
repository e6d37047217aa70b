//! PLY export of a point cloud, for viewers other than Foxglove (MeshLab, CloudCompare, Open3D).
//!
//! One `vertex` element with `float x, y, z` (metres), `uchar red, green, blue` (the `[0, 1]`
//! colours scaled by 255 and rounded to nearest), and, when the cloud has labels, `ushort label`
//! or `uint label`. ASCII writes each `f32` in its shortest form that parses back to the same
//! bits; binary is little-endian with no padding.

use std::io::{self, Write};
use std::path::{Path, PathBuf};

use thiserror::Error;

use crate::atomic::{AtomicError, write_atomically};
use crate::cloud::{Labels, PointCloud};

/// PLY body encoding.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum PlyFormat {
    /// Human-readable text, one vertex per line.
    Ascii,
    /// `binary_little_endian 1.0`: compact and fast.
    #[default]
    BinaryLittleEndian,
}

/// Failure to write a PLY file.
#[derive(Debug, Error)]
#[error("{}: cannot {action}: {source}", path.display())]
pub struct PlyError {
    /// What was being done.
    pub action: &'static str,
    /// The file involved (temporary or target).
    pub path: PathBuf,
    /// The OS error.
    #[source]
    pub source: io::Error,
}

/// A colour channel in `[0, 1]` as a PLY `uchar`.
pub fn color_to_u8(c: f32) -> u8 {
    (c.clamp(0.0, 1.0) * 255.0).round() as u8
}

/// Writes the PLY encoding of `cloud` to `w`.
///
/// # Errors
/// The writer's I/O errors.
pub fn write_ply_to<W: Write>(mut w: W, cloud: &PointCloud, format: PlyFormat) -> io::Result<()> {
    let format_line = match format {
        PlyFormat::Ascii => "ascii",
        PlyFormat::BinaryLittleEndian => "binary_little_endian",
    };
    write!(
        w,
        "ply\nformat {format_line} 1.0\ncomment edf-data point cloud, positions in metres\n\
         element vertex {}\nproperty float x\nproperty float y\nproperty float z\n\
         property uchar red\nproperty uchar green\nproperty uchar blue\n",
        cloud.len()
    )?;
    match cloud.labels() {
        None => {}
        Some(Labels::U16(_)) => writeln!(w, "property ushort label")?,
        Some(Labels::U32(_)) => writeln!(w, "property uint label")?,
    }
    writeln!(w, "end_header")?;
    let labels = cloud.labels();
    for (i, (p, c)) in cloud.points().iter().zip(cloud.colors()).enumerate() {
        let rgb = c.map(color_to_u8);
        match format {
            PlyFormat::Ascii => {
                write!(
                    w,
                    "{} {} {} {} {} {}",
                    p.x, p.y, p.z, rgb[0], rgb[1], rgb[2]
                )?;
                if let Some(l) = labels {
                    write!(w, " {}", l.get(i).expect("one label per point"))?;
                }
                writeln!(w)?;
            }
            PlyFormat::BinaryLittleEndian => {
                let mut rec = [0u8; 19];
                rec[0..4].copy_from_slice(&p.x.to_le_bytes());
                rec[4..8].copy_from_slice(&p.y.to_le_bytes());
                rec[8..12].copy_from_slice(&p.z.to_le_bytes());
                rec[12..15].copy_from_slice(&rgb);
                let n = match labels {
                    None => 15,
                    Some(Labels::U16(l)) => {
                        rec[15..17].copy_from_slice(&l[i].to_le_bytes());
                        17
                    }
                    Some(Labels::U32(l)) => {
                        rec[15..19].copy_from_slice(&l[i].to_le_bytes());
                        19
                    }
                };
                w.write_all(&rec[..n])?;
            }
        }
    }
    w.flush()
}

/// Writes `cloud` as a PLY file at `path`, atomically (temporary file, fsync, rename).
///
/// # Errors
/// [`PlyError`] naming the file and the step that failed; the target is then untouched.
pub fn write_ply(path: &Path, cloud: &PointCloud, format: PlyFormat) -> Result<(), PlyError> {
    write_atomically(path, |w| write_ply_to(w, cloud, format)).map_err(|e| match e {
        AtomicError::Io {
            action,
            path,
            source,
        } => PlyError {
            action,
            path,
            source,
        },
        AtomicError::Inner(source) => PlyError {
            action: "write",
            path: path.to_path_buf(),
            source,
        },
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Point3;

    fn cloud(labels: Option<Labels>) -> PointCloud {
        PointCloud::try_new(
            vec![
                Point3::new(0.1, -2.5, 1e-3),
                Point3::new(0.0, 1.0, 0.333_333_34),
            ],
            vec![[0.0, 0.5, 1.0], [0.2, 0.002, 0.998]],
            labels,
        )
        .unwrap()
    }

    fn to_bytes(c: &PointCloud, f: PlyFormat) -> Vec<u8> {
        let mut v = Vec::new();
        write_ply_to(&mut v, c, f).unwrap();
        v
    }

    #[test]
    fn ascii_header_and_rows() {
        let text = String::from_utf8(to_bytes(&cloud(None), PlyFormat::Ascii)).unwrap();
        let expected = "ply\nformat ascii 1.0\ncomment edf-data point cloud, positions in metres\n\
                        element vertex 2\nproperty float x\nproperty float y\nproperty float z\n\
                        property uchar red\nproperty uchar green\nproperty uchar blue\nend_header\n\
                        0.1 -2.5 0.001 0 128 255\n0 1 0.33333334 51 1 254\n";
        assert_eq!(text, expected);
        // Every coordinate parses back to its exact f32.
        let row: Vec<f32> = text
            .lines()
            .nth(12)
            .unwrap()
            .split(' ')
            .take(3)
            .map(|t| t.parse().unwrap())
            .collect();
        assert_eq!(row[2].to_bits(), 0.333_333_34f32.to_bits());
    }

    #[test]
    fn ascii_with_labels() {
        let text = String::from_utf8(to_bytes(
            &cloud(Some(Labels::U32(vec![7, 70000]))),
            PlyFormat::Ascii,
        ))
        .unwrap();
        assert!(text.contains("property uchar blue\nproperty uint label\nend_header\n"));
        assert!(
            text.ends_with(" 255 7\n0 1 0.33333334 51 1 254 70000\n"),
            "{text}"
        );
    }

    #[test]
    fn binary_layout() {
        let c = cloud(Some(Labels::U16(vec![3, 65535])));
        let bytes = to_bytes(&c, PlyFormat::BinaryLittleEndian);
        let marker = b"end_header\n";
        let at = bytes
            .windows(marker.len())
            .position(|w| w == marker)
            .unwrap()
            + marker.len();
        let header = std::str::from_utf8(&bytes[..at]).unwrap();
        assert!(header.starts_with("ply\nformat binary_little_endian 1.0\n"));
        assert!(header.contains("element vertex 2\n"));
        assert!(header.contains("property ushort label\n"));
        let body = &bytes[at..];
        assert_eq!(body.len(), 2 * 17);
        assert_eq!(&body[0..4], &0.1f32.to_le_bytes());
        assert_eq!(&body[4..8], &(-2.5f32).to_le_bytes());
        assert_eq!(&body[12..15], &[0, 128, 255]);
        assert_eq!(&body[15..17], &3u16.to_le_bytes());
        assert_eq!(&body[17 + 8..17 + 12], &0.333_333_34f32.to_le_bytes());
        assert_eq!(&body[32..34], &65535u16.to_le_bytes());
    }

    #[test]
    fn empty_cloud_is_a_valid_file() {
        let text = String::from_utf8(to_bytes(&PointCloud::empty(), PlyFormat::Ascii)).unwrap();
        assert!(text.contains("element vertex 0\n") && text.ends_with("end_header\n"));
    }
}
