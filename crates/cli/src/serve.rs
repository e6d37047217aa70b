//! `edf serve`: an HTTP inference server over one loaded run (docs/SERVE.md).
//!
//! The models load once at start ([`Engine::load`]). Requests are parsed and their clouds
//! checked on the async runtime (axum on tokio), then handed to one worker thread through a
//! bounded queue (`--queue N` waiting jobs): a full queue answers 503 at once, and every
//! accepted job answers exactly once (its reply channel is dropped only after the worker sent
//! the answer; a worker failure answers 500). The worker owns a bounded LRU cache of scenes
//! and their encodings, keyed by the scene cloud's digest (`scene_id`): a place request may
//! pass the `scene_id` a pick answered instead of the cloud, and a request whose scene cloud
//! is already cached reuses its encodings; results do not depend on the cache
//! (`infer::engine`, "Determinism").

use std::net::SocketAddr;
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use anyhow::{Context, Result};
use axum::extract::rejection::JsonRejection;
use axum::http::StatusCode;
use axum::response::{IntoResponse, Response};
use axum::routing::{get, post};
use axum::{Json, Router};
use edf_data::{PointCloud, RawCloud};
use serde::{Deserialize, Serialize};
use serde_json::json;
use tokio::sync::{mpsc, oneshot};

use crate::infer::engine::{CloudId, Engine, SamplingArgs, SceneEncodings};
use crate::infer::{CloudInfo, DEFAULT_PICK_GRASP, InferReport};
use crate::run::Stage;

/// Arguments of `edf serve`.
#[derive(Debug, Clone, clap::Args)]
pub struct ServeArgs {
    /// The run's models and the sampling settings.
    #[command(flatten)]
    pub sampling: SamplingArgs,
    /// Address to listen on (port 0: any free port, printed at start).
    #[arg(long, default_value = "127.0.0.1:8080")]
    pub addr: SocketAddr,
    /// Requests that may wait for the worker; one more beyond them is answered 503.
    #[arg(long, default_value_t = 8)]
    pub queue: usize,
    /// Scenes whose encodings are kept (least recently used evicted first).
    #[arg(long, default_value_t = 8)]
    pub cache: usize,
    /// Largest request body (MiB).
    #[arg(long, default_value_t = 256)]
    pub max_body_mib: usize,
}

/// The body of `POST /v1/pick` and `POST /v1/place`.
#[derive(Debug, Clone, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StageRequest {
    /// Scene cloud points `[x, y, z]` (world frame, metres); or give `scene_id`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene: Option<Vec<[f64; 3]>>,
    /// Scene colours `[r, g, b]` in `[0, 1]`, one per point (default grey).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene_colors: Option<Vec<[f32; 3]>>,
    /// The `scene_id` of an earlier answer, instead of `scene`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scene_id: Option<String>,
    /// Grasp cloud points (TCP frame, metres): optional for the pick (the open gripper),
    /// required for the place.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grasp: Option<Vec<[f64; 3]>>,
    /// Grasp colours.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub grasp_colors: Option<Vec<[f32; 3]>>,
    /// Seed of the cascade (default 0).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub seed: Option<u64>,
    /// Poses to sample (default 20 for the pick, 10 for the place).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub samples: Option<usize>,
}

/// An error answer: `{"error": message, "code": code}` with an HTTP status.
#[derive(Debug, Clone)]
pub struct ApiError {
    /// The status.
    pub status: StatusCode,
    /// A short stable code (`bad_json`, `empty`, `non_finite`, `units`, `nothing_in_crop`,
    /// `colors`, `missing_field`, `bad_field`, `unknown_scene`, `queue_full`, `failed`).
    pub code: &'static str,
    /// What is wrong, naming the field.
    pub message: String,
}

impl ApiError {
    fn new(status: StatusCode, code: &'static str, message: impl Into<String>) -> Self {
        Self {
            status,
            code,
            message: message.into(),
        }
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (
            self.status,
            Json(json!({ "error": self.message, "code": self.code })),
        )
            .into_response()
    }
}

/// Where a job's scene comes from.
enum SceneInput {
    Cloud(PointCloud),
    Id(CloudId),
}

struct Job {
    stage: Stage,
    scene: SceneInput,
    scene_info: Option<CloudInfo>,
    grasp: PointCloud,
    grasp_info: CloudInfo,
    seed: u64,
    samples: usize,
    queued_at: Instant,
    reply: oneshot::Sender<Result<InferReport, ApiError>>,
}

struct AppState {
    engine: Arc<Engine>,
    jobs: mpsc::Sender<Job>,
    queued: Arc<AtomicUsize>,
    queue: usize,
    cache: usize,
}

/// A bounded least-recently-used cache of scenes (most recent last).
struct SceneCache {
    cap: usize,
    scenes: Vec<SceneEncodings>,
}

impl SceneCache {
    fn take(&mut self, id: CloudId) -> Option<SceneEncodings> {
        let i = self.scenes.iter().position(|s| s.id() == id)?;
        Some(self.scenes.remove(i))
    }

    fn put(&mut self, s: SceneEncodings) {
        if self.cap == 0 {
            return;
        }
        if self.scenes.len() >= self.cap {
            self.scenes.remove(0);
        }
        self.scenes.push(s);
    }
}

fn worker(
    engine: Arc<Engine>,
    mut jobs: mpsc::Receiver<Job>,
    queued: Arc<AtomicUsize>,
    cap: usize,
) {
    let mut cache = SceneCache {
        cap,
        scenes: Vec::new(),
    };
    while let Some(job) = jobs.blocking_recv() {
        queued.fetch_sub(1, Ordering::SeqCst);
        let queue_s = job.queued_at.elapsed().as_secs_f64();
        let answer = run_job(&engine, &mut cache, &job, queue_s);
        // The client may have gone; the answer is then dropped.
        let _ = job.reply.send(answer);
    }
}

fn run_job(
    engine: &Engine,
    cache: &mut SceneCache,
    job: &Job,
    queue_s: f64,
) -> Result<InferReport, ApiError> {
    let mut scene = match &job.scene {
        SceneInput::Cloud(c) => {
            let id = CloudId::of(c);
            cache
                .take(id)
                .unwrap_or_else(|| SceneEncodings::new(c.clone()))
        }
        SceneInput::Id(id) => cache.take(*id).ok_or_else(|| {
            ApiError::new(
                StatusCode::NOT_FOUND,
                "unknown_scene",
                format!(
                    "scene_id {id}: no such scene in the cache (never sent, or evicted: the \
                     server keeps the last {}); send the scene cloud instead",
                    cache.cap
                ),
            )
        })?,
    };
    let result = engine.infer(job.stage, &mut scene, &job.grasp, job.seed, job.samples);
    let scene_info = job.scene_info.clone().unwrap_or_else(|| CloudInfo {
        source: format!("scene_id {}", scene.id()),
        points: scene.cloud().len(),
        points_in_crop: scene.cloud().len(),
    });
    let id = scene.id();
    cache.put(scene);
    let inf = result.map_err(|e| {
        ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "failed",
            format!("{e:#}"),
        )
    })?;
    let mut r = InferReport::new(
        engine,
        job.stage,
        job.seed,
        id,
        scene_info,
        job.grasp_info.clone(),
        &inf,
    );
    r.timings.queue_s = Some(queue_s);
    Ok(r)
}

fn raw(points: Vec<[f64; 3]>, colors: Option<Vec<[f32; 3]>>) -> RawCloud {
    RawCloud { points, colors }
}

fn unprocessable(e: edf_data::CloudCheckError) -> ApiError {
    ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, e.code(), e.to_string())
}

/// A checked request: scene, its description, grasp cloud, its description, seed, samples.
type Prepared = (
    SceneInput,
    Option<CloudInfo>,
    PointCloud,
    CloudInfo,
    u64,
    usize,
);

/// Checks a request and builds its job (without the reply channel).
fn prepare(engine: &Engine, stage: Stage, req: StageRequest) -> Result<Prepared, ApiError> {
    let bad = |code, m: String| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, code, m);
    let samples = req.samples.unwrap_or(Engine::default_samples(stage));
    engine
        .check_samples("samples", samples)
        .map_err(|e| bad("bad_field", format!("{e:#}")))?;
    let (scene, scene_info) = match (req.scene, req.scene_id) {
        (Some(_), Some(_)) => {
            return Err(bad(
                "bad_field",
                "scene and scene_id: give one of them, not both".into(),
            ));
        }
        (None, None) => {
            return Err(bad(
                "missing_field",
                "scene: expected the scene cloud (an array of [x, y, z] in metres, world \
                 frame) or the scene_id of an earlier answer"
                    .into(),
            ));
        }
        (None, Some(id)) => {
            if req.scene_colors.is_some() {
                return Err(bad(
                    "bad_field",
                    "scene_colors: only with scene, not with scene_id".into(),
                ));
            }
            let id = CloudId::parse(&id).map_err(|e| bad("bad_field", format!("{e:#}")))?;
            (SceneInput::Id(id), None)
        }
        (Some(p), None) => {
            let c = engine
                .check_scene(&raw(p, req.scene_colors), "scene")
                .map_err(unprocessable)?;
            let info = CloudInfo {
                source: "request field scene".into(),
                points: c.input_points,
                points_in_crop: c.cloud.len(),
            };
            (SceneInput::Cloud(c.cloud), Some(info))
        }
    };
    let (grasp, grasp_info) = match req.grasp {
        Some(p) => {
            let c = engine
                .check_grasp(stage, &raw(p, req.grasp_colors), "grasp")
                .map_err(unprocessable)?;
            let info = CloudInfo {
                source: "request field grasp".into(),
                points: c.input_points,
                points_in_crop: c.cloud.len(),
            };
            (c.cloud, info)
        }
        None => match engine.default_grasp(stage) {
            Some(g) => (
                g.clone(),
                CloudInfo {
                    source: DEFAULT_PICK_GRASP.into(),
                    points: g.len(),
                    points_in_crop: g.len(),
                },
            ),
            None => {
                return Err(bad(
                    "missing_field",
                    "grasp: required for the place (the gripper holding the object, an array \
                     of [x, y, z] in metres, TCP frame)"
                        .into(),
                ));
            }
        },
    };
    Ok((
        scene,
        scene_info,
        grasp,
        grasp_info,
        req.seed.unwrap_or(0),
        samples,
    ))
}

async fn stage_handler(
    state: Arc<AppState>,
    stage: Stage,
    body: Result<Json<StageRequest>, JsonRejection>,
) -> Result<Json<InferReport>, ApiError> {
    let Json(req) =
        body.map_err(|e| ApiError::new(StatusCode::BAD_REQUEST, "bad_json", e.body_text()))?;
    let engine = state.engine.clone();
    // Checking a large cloud is linear work: off the async threads too.
    let prepared = tokio::task::spawn_blocking(move || prepare(&engine, stage, req))
        .await
        .map_err(|e| {
            ApiError::new(
                StatusCode::INTERNAL_SERVER_ERROR,
                "failed",
                format!("checking the request: {e}"),
            )
        })??;
    let (scene, scene_info, grasp, grasp_info, seed, samples) = prepared;
    let (tx, rx) = oneshot::channel();
    let job = Job {
        stage,
        scene,
        scene_info,
        grasp,
        grasp_info,
        seed,
        samples,
        queued_at: Instant::now(),
        reply: tx,
    };
    state.queued.fetch_add(1, Ordering::SeqCst);
    if let Err(e) = state.jobs.try_send(job) {
        state.queued.fetch_sub(1, Ordering::SeqCst);
        let why = match e {
            mpsc::error::TrySendError::Full(_) => format!(
                "the queue is full ({} requests waiting): retry later",
                state.queue
            ),
            mpsc::error::TrySendError::Closed(_) => "the worker has stopped".into(),
        };
        return Err(ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            "queue_full",
            why,
        ));
    }
    match rx.await {
        Ok(answer) => answer.map(Json),
        Err(_) => Err(ApiError::new(
            StatusCode::INTERNAL_SERVER_ERROR,
            "failed",
            "the worker dropped the request without an answer",
        )),
    }
}

/// The router of the server (`GET /health`, `POST /v1/pick`, `POST /v1/place`) over a loaded
/// engine, with its worker thread started.
///
/// # Errors
/// The worker thread cannot be started, or `queue` is 0.
pub fn router(engine: Engine, queue: usize, cache: usize, max_body: usize) -> Result<Router> {
    anyhow::ensure!(queue >= 1, "--queue {queue}: expected at least 1");
    let engine = Arc::new(engine);
    let (tx, rx) = mpsc::channel(queue);
    let queued = Arc::new(AtomicUsize::new(0));
    {
        let (engine, queued) = (engine.clone(), queued.clone());
        // The worker's loop runs on its own pool (`crate::pool`: kernels called from a pool
        // worker run inline). Not the process's pipeline pool: `edf serve` itself holds a
        // worker of that one for as long as it serves, which with one thread would leave
        // none for the jobs. Its thread count is rayon's default, as the pipeline pool's.
        let pool = crate::pool::builder()
            .thread_name(|i| format!("edf-serve-worker-{i}"))
            .build()
            .context("starting the worker thread")?;
        std::thread::Builder::new()
            .name("edf-serve-queue".into())
            .spawn(move || pool.install(|| worker(engine, rx, queued, cache)))
            .context("starting the worker thread")?;
    }
    let state = Arc::new(AppState {
        engine,
        jobs: tx,
        queued,
        queue,
        cache,
    });
    let pick = {
        let s = state.clone();
        move |body| stage_handler(s, Stage::Pick, body)
    };
    let place = {
        let s = state.clone();
        move |body| stage_handler(s, Stage::Place, body)
    };
    let health = {
        let s = state.clone();
        move || async move {
            let info = s.engine.info();
            Json(json!({
                "status": "ok",
                "run": s.engine.run().root().display().to_string(),
                "task": info.task.name(),
                "queue_capacity": s.queue,
                "queued": s.queued.load(Ordering::SeqCst),
                "cache_capacity": s.cache,
            }))
        }
    };
    Ok(Router::new()
        .route("/health", get(health))
        .route("/v1/pick", post(pick))
        .route("/v1/place", post(place))
        .layer(axum::extract::DefaultBodyLimit::max(max_body)))
}

/// Runs `edf serve` until interrupted.
///
/// # Errors
/// The run cannot be loaded, the address cannot be bound, or the server fails.
pub fn run(args: &ServeArgs) -> Result<()> {
    let t = Instant::now();
    let engine = Engine::load(&args.sampling)?;
    let app = router(engine, args.queue, args.cache, args.max_body_mib << 20)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .enable_all()
        .build()
        .context("starting the tokio runtime")?;
    rt.block_on(async move {
        let listener = tokio::net::TcpListener::bind(args.addr)
            .await
            .with_context(|| format!("--addr {}: cannot listen", args.addr))?;
        let addr = listener.local_addr()?;
        // The first line on stdout is the address (tests and scripts read it).
        println!("listening on http://{addr}");
        eprintln!(
            "edf serve: {} loaded in {:.1} s; queue {}, cache {} scenes",
            args.sampling.run.display(),
            t.elapsed().as_secs_f64(),
            args.queue,
            args.cache
        );
        use std::io::Write as _;
        std::io::stdout().flush()?;
        axum::serve(listener, app)
            .await
            .context("the HTTP server failed")
    })
}

/// A blocking HTTP/1.1 request on a fresh connection (`Connection: close`), for the tests and
/// the load-test tool: returns the status and the body.
///
/// # Errors
/// Connecting, writing or reading failing (no answer within 10 minutes), or an answer that
/// is not HTTP.
pub fn http_request(
    addr: SocketAddr,
    method: &str,
    path: &str,
    body: &[u8],
) -> Result<(u16, Vec<u8>)> {
    use std::io::{Read as _, Write as _};
    let mut s =
        std::net::TcpStream::connect(addr).with_context(|| format!("connecting to {addr}"))?;
    write!(
        s,
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: application/json\r\n\
         Content-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    )?;
    s.write_all(body)?;
    // A server that never answers is an error, not a hang.
    s.set_read_timeout(Some(std::time::Duration::from_secs(600)))?;
    let mut out = Vec::new();
    s.read_to_end(&mut out)
        .with_context(|| format!("reading the answer to {method} {path}"))?;
    let end = out
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .with_context(|| format!("{method} {path}: the answer has no header end"))?;
    let head = String::from_utf8_lossy(&out[..end]).to_string();
    let status: u16 = head
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .with_context(|| format!("{method} {path}: no status in {head:?}"))?;
    anyhow::ensure!(
        !head
            .to_ascii_lowercase()
            .contains("transfer-encoding: chunked"),
        "{method} {path}: chunked answers are not read by this client"
    );
    Ok((status, out[end + 4..].to_vec()))
}
