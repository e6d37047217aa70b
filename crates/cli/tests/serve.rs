//! `edf serve` end to end on a tiny untrained run: health, a pick, a place by the pick's
//! `scene_id` (the same answer as with the cloud), bad requests with their status and code,
//! and an overload that answers 503 while every request gets exactly one answer.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};

mod common;
use common::tiny_run;

use edf_cli::infer::InferReport;
use edf_cli::serve::http_request;
use serde_json::{Value, json};

struct Server {
    child: Child,
    addr: SocketAddr,
}

impl Drop for Server {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn start(run: &std::path::Path, queue: usize) -> Server {
    let mut child = Command::new(env!("CARGO_BIN_EXE_edf"))
        .args([
            "serve",
            "--run",
            run.to_str().unwrap(),
            "--addr",
            "127.0.0.1:0",
        ])
        .args(["--queue", &queue.to_string(), "--langevin-steps", "2"])
        .args(["--drop-lowest", "1", "--drop-highest", "1"])
        // One thread, as docs/SERVE.md runs it: the serve worker must not wait for a worker
        // of the pool that `edf serve` itself occupies (`edf_cli::pool`).
        .env("RAYON_NUM_THREADS", "1")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line
        .trim()
        .strip_prefix("listening on http://")
        .unwrap_or_else(|| panic!("unexpected first line {line:?}"))
        .parse()
        .unwrap();
    Server { child, addr }
}

fn scene() -> Vec<[f64; 3]> {
    let mut p = Vec::new();
    for i in 0..15 {
        for j in 0..15 {
            p.push([-0.15 + 0.02 * i as f64, -0.15 + 0.02 * j as f64, 0.0]);
            if i % 3 == 0 && j % 3 == 0 {
                p.push([-0.05 + 0.007 * i as f64, -0.05 + 0.007 * j as f64, 0.06]);
            }
        }
    }
    p
}

fn grasp() -> Vec<[f64; 3]> {
    (0..80)
        .map(|k| {
            let a = k as f64 * 0.3;
            [0.03 * a.cos(), 0.03 * a.sin(), 0.02 + 0.001 * k as f64]
        })
        .collect()
}

fn post(addr: SocketAddr, path: &str, body: &Value) -> (u16, Value) {
    let (status, bytes) = http_request(addr, "POST", path, body.to_string().as_bytes()).unwrap();
    let v = serde_json::from_slice(&bytes).unwrap_or_else(|e| {
        panic!(
            "{path} {status}: not JSON ({e}): {}",
            String::from_utf8_lossy(&bytes)
        )
    });
    (status, v)
}

/// The answer without what depends on the request's path to it (wall times, the cache, the
/// scene's source).
fn essence(mut v: Value) -> Value {
    let o = v.as_object_mut().unwrap();
    for k in ["timings", "cached_encodings", "scene"] {
        o.remove(k);
    }
    v
}

#[test]
fn serve_answers_pick_place_errors_and_overload() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    tiny_run(&run);
    let server = start(&run, 1);
    let addr = server.addr;

    let (status, body) = http_request(addr, "GET", "/health", b"").unwrap();
    let health: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!((status, health["status"].as_str()), (200, Some("ok")));
    assert_eq!(health["queue_capacity"], 1);

    // Pick with the default grasp cloud.
    let (status, pick) = post(
        addr,
        "/v1/pick",
        &json!({ "scene": scene(), "seed": 3, "samples": 4 }),
    );
    assert_eq!(status, 200, "{pick}");
    let pick: InferReport = serde_json::from_value(pick).unwrap();
    assert_eq!((pick.samples, pick.ranked.len()), (4, 2));
    let t = &pick.timings;
    assert!(t.queue_s.is_some() && t.encode_s > 0.0 && t.sample_s > 0.0);
    assert_eq!(pick.scene.points, scene().len());

    // The place by scene_id reuses the cached scene; its answer is the one the cloud gives.
    let by_id = json!({ "scene_id": pick.scene_id, "grasp": grasp(), "seed": 5, "samples": 4 });
    let (status, a) = post(addr, "/v1/place", &by_id);
    assert_eq!(status, 200, "{a}");
    assert!(
        a["scene"]["source"]
            .as_str()
            .unwrap()
            .starts_with("scene_id")
    );
    let (status, b) = post(
        addr,
        "/v1/place",
        &json!({ "scene": scene(), "grasp": grasp(), "seed": 5, "samples": 4 }),
    );
    assert_eq!(status, 200, "{b}");
    assert_eq!(
        b["cached_encodings"], 3,
        "the place models' encodings were cached by the first place"
    );
    assert_eq!(essence(a), essence(b));

    // Bad requests: the status, the code and the field or cloud in the message.
    let cm: Vec<[f64; 3]> = scene().iter().map(|p| p.map(|v| v * 100.0)).collect();
    let cases = [
        (
            "/v1/pick",
            json!({ "scene": cm }),
            422,
            "units",
            "centimetres",
        ),
        ("/v1/pick", json!({ "scene": [] }), 422, "empty", "scene"),
        (
            "/v1/pick",
            json!({ "scene": [[5.0, 5.0, 5.0]] }),
            422,
            "nothing_in_crop",
            "scene",
        ),
        (
            "/v1/place",
            json!({ "scene": scene() }),
            422,
            "missing_field",
            "grasp",
        ),
        ("/v1/pick", json!({}), 422, "missing_field", "scene"),
        (
            "/v1/pick",
            json!({ "scene": scene(), "samples": 1 }),
            422,
            "bad_field",
            "samples",
        ),
        (
            "/v1/place",
            json!({ "scene_id": "0123456789abcdef0123456789abcdef", "grasp": grasp() }),
            404,
            "unknown_scene",
            "scene_id",
        ),
    ];
    for (path, body, want, code, word) in cases {
        let (status, v) = post(addr, path, &body);
        assert_eq!((status, v["code"].as_str()), (want, Some(code)), "{v}");
        assert!(v["error"].as_str().unwrap().contains(word), "{v}");
    }
    let (status, body) = http_request(addr, "POST", "/v1/pick", b"{not json").unwrap();
    let v: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!((status, v["code"].as_str()), (400, Some("bad_json")));

    // Overload: one job running and one waiting at most; the rest answer 503 at once. Every
    // request gets exactly one answer.
    let n = 8;
    let heavy = json!({ "scene": scene(), "samples": 1000 }).to_string();
    let answers: Vec<(u16, Value)> = std::thread::scope(|s| {
        let hs: Vec<_> = (0..n)
            .map(|_| {
                s.spawn(|| {
                    let (st, b) = http_request(addr, "POST", "/v1/pick", heavy.as_bytes()).unwrap();
                    (st, serde_json::from_slice::<Value>(&b).unwrap())
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    assert_eq!(answers.len(), n);
    let ok = answers.iter().filter(|(s, _)| *s == 200).count();
    let full = answers
        .iter()
        .filter(|(s, v)| *s == 503 && v["code"] == "queue_full")
        .count();
    assert_eq!(ok + full, n, "{answers:?}");
    assert!(ok >= 1 && full >= 1, "{ok} answered, {full} refused");
    let (_, body) = http_request(addr, "GET", "/health", b"").unwrap();
    let health: Value = serde_json::from_slice(&body).unwrap();
    assert_eq!(health["queued"], 0);
}
