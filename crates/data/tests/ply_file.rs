//! PLY files on disk.

mod common;

use edf_data::{Labels, PlyFormat, write_ply};

#[test]
fn ply_file_header_and_body() {
    let dir = common::scratch_dir("ply");
    let mut rng = common::Mix(3);
    let cloud = common::cloud(&mut rng, 100, Some("u32"));
    let bin = dir.join("cloud.ply");
    write_ply(&bin, &cloud, PlyFormat::BinaryLittleEndian).unwrap();
    let bytes = std::fs::read(&bin).unwrap();
    let marker = b"end_header\n";
    let at = bytes
        .windows(marker.len())
        .position(|w| w == marker)
        .unwrap()
        + marker.len();
    let header = std::str::from_utf8(&bytes[..at]).unwrap();
    assert!(header.contains("element vertex 100\n") && header.contains("property uint label\n"));
    assert_eq!(bytes.len() - at, 100 * (12 + 3 + 4));
    // The last vertex's label is the cloud's last label.
    let Some(Labels::U32(l)) = cloud.labels() else {
        unreachable!()
    };
    assert_eq!(&bytes[bytes.len() - 4..], &l[99].to_le_bytes());

    let txt = dir.join("cloud_ascii.ply");
    write_ply(&txt, &cloud, PlyFormat::Ascii).unwrap();
    let text = std::fs::read_to_string(&txt).unwrap();
    let rows: Vec<&str> = text.split("end_header\n").nth(1).unwrap().lines().collect();
    assert_eq!(rows.len(), 100);
    for (row, p) in rows.iter().zip(cloud.points()) {
        let v: Vec<f32> = row.split(' ').take(3).map(|t| t.parse().unwrap()).collect();
        assert_eq!(
            [v[0], v[1], v[2]].map(f32::to_bits),
            [p.x, p.y, p.z].map(f32::to_bits)
        );
    }
}

#[test]
fn ply_error_names_the_file() {
    let dir = common::scratch_dir("ply_err");
    let path = dir.join("missing").join("x.ply");
    let e = write_ply(&path, &edf_data::PointCloud::empty(), PlyFormat::Ascii).unwrap_err();
    assert!(e.to_string().contains("x.ply"), "{e}");
}
