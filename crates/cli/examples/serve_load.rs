//! Load test of a running `edf serve` on loopback: `--requests` pick requests at each
//! concurrency level of `--levels` (default 8 requests at 1 and at 4 concurrent clients),
//! bounded by `--timeout-s` in all, reporting the p50 and p99 latency of each level with the
//! median queue, encode, sample and rank times the server reports (docs/PERFORMANCE.md,
//! "edf serve").
//!
//! Request `i` sends the scene cloud without its point `i`, so every request is a new scene
//! (no cached encodings) unless `--same-scene` is given.
//!
//! ```text
//! cargo run --release -p edf-cli --example serve_load -- --addr 127.0.0.1:8080 \
//!     --scene runs/example/pick_scene.ply --requests 8 --levels 1,4
//! ```

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Parser;
use edf_cli::infer::InferReport;
use edf_cli::serve::http_request;

#[derive(Parser)]
struct Args {
    /// The server.
    #[arg(long, default_value = "127.0.0.1:8080")]
    addr: SocketAddr,
    /// The scene cloud (.ply or .mcap), world frame, metres.
    #[arg(long)]
    scene: PathBuf,
    /// Requests per concurrency level.
    #[arg(long, default_value_t = 8)]
    requests: usize,
    /// Concurrent clients, a comma list.
    #[arg(long, default_value = "1,4")]
    levels: String,
    /// Samples per request (default: the server's, 20 for the pick).
    #[arg(long)]
    samples: Option<usize>,
    /// Send the same scene every time (its encodings are then cached).
    #[arg(long)]
    same_scene: bool,
    /// Stop sending new requests after this long (seconds, all levels together).
    #[arg(long, default_value_t = 900)]
    timeout_s: u64,
}

fn pct(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let k = ((p * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
    sorted[k - 1]
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    pct(&v, 0.5)
}

fn main() -> Result<()> {
    let a = Args::parse();
    let raw = edf_data::read_cloud_file(&a.scene, None, 0)?;
    let levels: Vec<usize> = a
        .levels
        .split(',')
        .map(|s| {
            s.trim()
                .parse()
                .context("--levels: expected a comma list of counts")
        })
        .collect::<Result<_>>()?;
    if levels.contains(&0) || a.requests == 0 {
        bail!("--levels and --requests must be at least 1");
    }
    let deadline = Instant::now() + Duration::from_secs(a.timeout_s);
    let body = |i: usize| {
        let mut pts = raw.points.clone();
        if !a.same_scene && pts.len() > 1 {
            pts.remove(i % pts.len());
        }
        let mut v = serde_json::json!({ "scene": pts, "seed": i });
        if let Some(n) = a.samples {
            v["samples"] = n.into();
        }
        v.to_string()
    };
    println!(
        "| clients | requests | answered 200 | p50 latency (s) | p99 latency (s) | median queue (s) | median encode (s) | median sample (s) | median rank (s) |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (li, &c) in levels.iter().enumerate() {
        // Request bodies built before timing (a 150 000-point cloud is ~6 MB of JSON); each
        // level its own scenes, so no level finds another's encodings in the server's cache.
        let bodies: Vec<String> = (0..a.requests).map(|i| body(li * a.requests + i)).collect();
        let next = AtomicUsize::new(0);
        let results: Mutex<Vec<(u16, f64, Option<InferReport>)>> = Mutex::new(Vec::new());
        std::thread::scope(|s| {
            for _ in 0..c {
                s.spawn(|| {
                    loop {
                        let i = next.fetch_add(1, Ordering::SeqCst);
                        if i >= a.requests || Instant::now() > deadline {
                            break;
                        }
                        let t = Instant::now();
                        let r = http_request(a.addr, "POST", "/v1/pick", bodies[i].as_bytes());
                        let dt = t.elapsed().as_secs_f64();
                        let entry = match r {
                            Ok((st, b)) => (st, dt, serde_json::from_slice(&b).ok()),
                            Err(e) => {
                                eprintln!("request {i}: {e:#}");
                                (0, dt, None)
                            }
                        };
                        results.lock().expect("no poisoned lock").push(entry);
                    }
                });
            }
        });
        let res = results.into_inner().expect("no poisoned lock");
        let ok: Vec<&InferReport> = res
            .iter()
            .filter(|r| r.0 == 200)
            .filter_map(|r| r.2.as_ref())
            .collect();
        let mut lat: Vec<f64> = res.iter().filter(|r| r.0 == 200).map(|r| r.1).collect();
        lat.sort_by(f64::total_cmp);
        let m = |f: &dyn Fn(&InferReport) -> f64| median(ok.iter().map(|r| f(r)).collect());
        println!(
            "| {c} | {} | {} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} | {:.2} |",
            res.len(),
            ok.len(),
            pct(&lat, 0.5),
            pct(&lat, 0.99),
            m(&|r| r.timings.queue_s.unwrap_or(f64::NAN)),
            m(&|r| r.timings.encode_s),
            m(&|r| r.timings.sample_s),
            m(&|r| r.timings.rank_s),
        );
    }
    Ok(())
}
