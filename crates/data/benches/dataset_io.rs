//! Write and read throughput of a dataset file: one demonstration with 100 000-point scene
//! clouds and 10 001-point grasp clouds in both steps (220 002 points in all).
//!
//! `cargo bench -p edf-data --bench dataset_io`

// `criterion_group!` defines an undocumented public function.
#![allow(missing_docs)]

use std::hint::black_box;
use std::io::Cursor;
use std::path::Path;
use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use edf_data::{
    Compression, WriteOptions, decode_dataset, encode_dataset, read_dataset, write_dataset,
};

#[path = "../tests/common/mod.rs"]
mod common;

fn points(d: &edf_data::Dataset) -> u64 {
    d.demos
        .iter()
        .flat_map(|demo| [&demo.pick, &demo.place])
        .map(|s| (s.scene_cloud().len() + s.grasp_cloud().len()) as u64)
        .sum()
}

fn bench(c: &mut Criterion) {
    let dataset = common::dataset(42, 1, 100_000);
    let n = points(&dataset);
    let dir = std::env::temp_dir().join(format!("edf-data-bench-{}", std::process::id()));
    std::fs::create_dir_all(&dir).expect("bench scratch dir");

    let mut group = c.benchmark_group("dataset_100k");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(5))
        .throughput(Throughput::Elements(n));
    for compression in [Compression::None, Compression::Lz4, Compression::Zstd] {
        let options = WriteOptions { compression };
        let mut buf = Cursor::new(Vec::new());
        encode_dataset(&mut buf, &dataset, &options).expect("encode");
        let bytes = buf.into_inner();
        println!("{compression:?}: {} points, {} bytes", n, bytes.len());
        group.bench_with_input(
            BenchmarkId::new("encode", format!("{compression:?}")),
            &options,
            |b, options| {
                b.iter(|| {
                    let mut buf = Cursor::new(Vec::with_capacity(bytes.len()));
                    encode_dataset(&mut buf, black_box(&dataset), options).expect("encode");
                    buf.into_inner()
                });
            },
        );
        group.bench_with_input(
            BenchmarkId::new("decode", format!("{compression:?}")),
            &bytes,
            |b, bytes| {
                b.iter(|| decode_dataset(black_box(bytes), Path::new("mem")).expect("decode"))
            },
        );
    }
    // Through the file system: atomic write with fsync, and read.
    let path = dir.join("bench.mcap");
    let options = WriteOptions::default();
    group.bench_function("write_file/Zstd", |b| {
        b.iter(|| write_dataset(&path, black_box(&dataset), &options).expect("write"));
    });
    group.bench_function("read_file/Zstd", |b| {
        b.iter(|| read_dataset(black_box(&path)).expect("read"));
    });
    group.finish();
    let _ = std::fs::remove_dir_all(&dir);
}

criterion_group!(benches, bench);
criterion_main!(benches);
