//! A user's own point clouds: reading them from PLY and MCAP files ([`read_cloud_file`],
//! [`parse_ply`], [`decode_mcap_cloud`]) into unchecked [`RawCloud`]s, and the one check every
//! entry point (the `edf infer` command, the inference server, language bindings) runs before a
//! cloud reaches a model ([`check_cloud`]): not empty, finite coordinates, colours in `[0, 1]`,
//! coordinates in metres (a cloud about 100× or 1000× larger than the region the models were
//! trained on is reported as centimetres or millimetres), and at least one point left after
//! the crop to that region.
//!
//! PLY: `ascii` and `binary_little_endian` bodies; a `vertex` element with `float`/`double`
//! `x, y, z` and optional `red, green, blue` as `uchar` (0–255) or `float`/`double` (`[0, 1]`);
//! other properties and elements (faces, normals, labels) are read past and ignored.
//!
//! MCAP: `foxglove.PointCloud` messages in JSON encoding, with `FLOAT32` or `FLOAT64` `x, y,
//! z` fields and optional `red, green, blue` (`UINT8` 0–255 or floats in `[0, 1]`); the
//! message's `pose` is applied, so the points come out in its `frame_id`.

use std::path::Path;

use base64::Engine as _;
use nalgebra::{Isometry3, Point3, Quaternion, Translation3, UnitQuaternion};
use thiserror::Error;

use crate::cloud::PointCloud;
use crate::foxglove::Schema;

/// A cloud as read from a file or a request, not yet checked: positions in the file's
/// units (metres expected), colours in `[0, 1]` when the source has them.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RawCloud {
    /// Positions.
    pub points: Vec<[f64; 3]>,
    /// One RGB colour per point, if the source has colours.
    pub colors: Option<Vec<[f32; 3]>>,
}

/// A cloud file that cannot be read: the file and what is wrong.
#[derive(Debug, Clone, PartialEq, Error)]
#[error("{source_name}: {problem}")]
pub struct CloudReadError {
    /// The file (or other source) being read.
    pub source_name: String,
    /// What is wrong, and what was expected.
    pub problem: String,
}

fn read_err(source: &str, problem: impl Into<String>) -> CloudReadError {
    CloudReadError {
        source_name: source.to_string(),
        problem: problem.into(),
    }
}

/// Reads a PLY file (`.ply`) or an MCAP file (`.mcap`: the `index`-th `foxglove.PointCloud`
/// message on `topic`, or on the only topic that carries that schema when `topic` is `None`).
///
/// # Errors
/// [`CloudReadError`] naming the file: unreadable, an unknown extension, or what
/// [`parse_ply`] and [`decode_mcap_cloud`] reject.
pub fn read_cloud_file(
    path: &Path,
    topic: Option<&str>,
    index: usize,
) -> Result<RawCloud, CloudReadError> {
    let name = path.display().to_string();
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .map(str::to_ascii_lowercase);
    let bytes = std::fs::read(path).map_err(|e| read_err(&name, format!("cannot read: {e}")))?;
    match ext.as_deref() {
        Some("ply") => parse_ply(&bytes, &name),
        Some("mcap") => decode_mcap_cloud(&bytes, &name, topic, index),
        _ => Err(read_err(
            &name,
            "unknown cloud format (expected a .ply file or a .mcap file with foxglove.PointCloud \
             messages)",
        )),
    }
}

/// A PLY scalar type.
#[derive(Debug, Clone, Copy, PartialEq)]
enum PlyType {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    F32,
    F64,
}

impl PlyType {
    fn parse(s: &str) -> Option<Self> {
        Some(match s {
            "char" | "int8" => Self::I8,
            "uchar" | "uint8" => Self::U8,
            "short" | "int16" => Self::I16,
            "ushort" | "uint16" => Self::U16,
            "int" | "int32" => Self::I32,
            "uint" | "uint32" => Self::U32,
            "float" | "float32" => Self::F32,
            "double" | "float64" => Self::F64,
            _ => return None,
        })
    }

    fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::F64 => 8,
        }
    }

    fn is_float(self) -> bool {
        matches!(self, Self::F32 | Self::F64)
    }

    /// Little-endian value at the start of `b` (at least `size` bytes).
    fn read_le(self, b: &[u8]) -> f64 {
        match self {
            Self::I8 => f64::from(b[0] as i8),
            Self::U8 => f64::from(b[0]),
            Self::I16 => f64::from(i16::from_le_bytes([b[0], b[1]])),
            Self::U16 => f64::from(u16::from_le_bytes([b[0], b[1]])),
            Self::I32 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Self::U32 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Self::F32 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
            Self::F64 => f64::from_le_bytes(b[..8].try_into().expect("8 bytes")),
        }
    }
}

#[derive(Debug, Clone)]
enum PlyProperty {
    Scalar(String, PlyType),
    List(String, PlyType, PlyType),
}

#[derive(Debug, Clone)]
struct PlyElement {
    name: String,
    count: usize,
    properties: Vec<PlyProperty>,
}

/// Where the vertex columns are: property index of x, y, z and of the colours.
struct VertexColumns {
    xyz: [usize; 3],
    rgb: Option<([usize; 3], PlyType)>,
}

fn vertex_columns(e: &PlyElement, source: &str) -> Result<VertexColumns, CloudReadError> {
    let find = |want: &str| -> Result<Option<(usize, PlyType)>, CloudReadError> {
        for (i, p) in e.properties.iter().enumerate() {
            match p {
                PlyProperty::Scalar(n, t) if n == want => return Ok(Some((i, *t))),
                PlyProperty::List(n, ..) if n == want => {
                    return Err(read_err(
                        source,
                        format!("vertex property {want} is a list (expected a scalar)"),
                    ));
                }
                _ => {}
            }
        }
        Ok(None)
    };
    let mut xyz = [0usize; 3];
    for (k, axis) in ["x", "y", "z"].iter().enumerate() {
        let (i, t) = find(axis)?.ok_or_else(|| {
            read_err(
                source,
                format!(
                    "the vertex element has no property {axis} (expected float or double x, y, z)"
                ),
            )
        })?;
        if !t.is_float() {
            return Err(read_err(
                source,
                format!(
                    "vertex property {axis} is an integer type (expected float or double, in metres)"
                ),
            ));
        }
        xyz[k] = i;
    }
    let channels = [find("red")?, find("green")?, find("blue")?];
    let rgb = match channels {
        [None, None, None] => None,
        [Some(r), Some(g), Some(b)] => {
            let t = r.1;
            if g.1 != t || b.1 != t || !(t == PlyType::U8 || t.is_float()) {
                return Err(read_err(
                    source,
                    "vertex colours red, green, blue must all be uchar (0-255) or all float/double \
                     (0-1)",
                ));
            }
            Some(([r.0, g.0, b.0], t))
        }
        _ => {
            return Err(read_err(
                source,
                "the vertex element has some of red, green, blue but not all three",
            ));
        }
    };
    Ok(VertexColumns { xyz, rgb })
}

/// Parses a PLY file's bytes (`source` names it in errors).
///
/// # Errors
/// [`CloudReadError`]: not PLY, a malformed header, a big-endian body, no `vertex` element or
/// no `x, y, z`, a body shorter than the header declares, or a value that does not parse.
pub fn parse_ply(bytes: &[u8], source: &str) -> Result<RawCloud, CloudReadError> {
    let marker = b"end_header";
    let end = bytes
        .windows(marker.len())
        .position(|w| w == marker)
        .ok_or_else(|| read_err(source, "not a PLY file (no end_header line)"))?;
    let mut body_start = end + marker.len();
    // The header ends with "end_header\n" (or "\r\n").
    if bytes.get(body_start) == Some(&b'\r') {
        body_start += 1;
    }
    if bytes.get(body_start) == Some(&b'\n') {
        body_start += 1;
    }
    let header = std::str::from_utf8(&bytes[..end])
        .map_err(|_| read_err(source, "the PLY header is not text"))?;
    let mut lines = header.lines().map(str::trim);
    if lines.next() != Some("ply") {
        return Err(read_err(
            source,
            "not a PLY file (the first line is not `ply`)",
        ));
    }
    let mut ascii = None;
    let mut elements: Vec<PlyElement> = Vec::new();
    for (n, line) in lines.enumerate() {
        let at = n + 2;
        let words: Vec<&str> = line.split_whitespace().collect();
        match words.as_slice() {
            [] => {}
            ["comment", ..] | ["obj_info", ..] => {}
            ["format", f, _] => {
                ascii = Some(match *f {
                    "ascii" => true,
                    "binary_little_endian" => false,
                    "binary_big_endian" => {
                        return Err(read_err(
                            source,
                            "binary_big_endian PLY is not supported (expected ascii or \
                             binary_little_endian; convert the file, e.g. with Open3D or MeshLab)",
                        ));
                    }
                    other => {
                        return Err(read_err(
                            source,
                            format!("header line {at}: unknown PLY format {other:?}"),
                        ));
                    }
                });
            }
            ["element", name, count] => {
                let count = count.parse::<usize>().map_err(|_| {
                    read_err(
                        source,
                        format!("header line {at}: element count {count:?} is not a number"),
                    )
                })?;
                elements.push(PlyElement {
                    name: (*name).to_string(),
                    count,
                    properties: Vec::new(),
                });
            }
            ["property", "list", ct, vt, name] => {
                let (Some(ct), Some(vt)) = (PlyType::parse(ct), PlyType::parse(vt)) else {
                    return Err(read_err(
                        source,
                        format!("header line {at}: unknown property type in {line:?}"),
                    ));
                };
                elements
                    .last_mut()
                    .ok_or_else(|| {
                        read_err(
                            source,
                            format!("header line {at}: property before any element"),
                        )
                    })?
                    .properties
                    .push(PlyProperty::List((*name).to_string(), ct, vt));
            }
            ["property", t, name] => {
                let t = PlyType::parse(t).ok_or_else(|| {
                    read_err(
                        source,
                        format!("header line {at}: unknown property type {t:?}"),
                    )
                })?;
                elements
                    .last_mut()
                    .ok_or_else(|| {
                        read_err(
                            source,
                            format!("header line {at}: property before any element"),
                        )
                    })?
                    .properties
                    .push(PlyProperty::Scalar((*name).to_string(), t));
            }
            _ => {
                return Err(read_err(
                    source,
                    format!("header line {at}: cannot parse {line:?}"),
                ));
            }
        }
    }
    let ascii = ascii.ok_or_else(|| read_err(source, "the PLY header has no format line"))?;
    let vi = elements
        .iter()
        .position(|e| e.name == "vertex")
        .ok_or_else(|| read_err(source, "the PLY file has no vertex element"))?;
    let cols = vertex_columns(&elements[vi], source)?;
    let body = &bytes[body_start..];
    if ascii {
        parse_ascii_body(body, &elements, vi, &cols, source)
    } else {
        parse_binary_body(body, &elements, vi, &cols, source)
    }
}

fn vertex_from(values: &[f64], cols: &VertexColumns) -> ([f64; 3], Option<[f32; 3]>) {
    let p = cols.xyz.map(|i| values[i]);
    let c = cols.rgb.map(|(idx, t)| {
        idx.map(|i| {
            if t == PlyType::U8 {
                (values[i] / 255.0) as f32
            } else {
                values[i] as f32
            }
        })
    });
    (p, c)
}

fn parse_ascii_body(
    body: &[u8],
    elements: &[PlyElement],
    vi: usize,
    cols: &VertexColumns,
    source: &str,
) -> Result<RawCloud, CloudReadError> {
    let text = std::str::from_utf8(body)
        .map_err(|_| read_err(source, "the ascii PLY body is not text"))?;
    let mut lines = text.lines().filter(|l| !l.trim().is_empty());
    let mut out = RawCloud {
        points: Vec::with_capacity(elements[vi].count),
        colors: cols.rgb.map(|_| Vec::with_capacity(elements[vi].count)),
    };
    for (ei, e) in elements.iter().enumerate().take(vi + 1) {
        for row in 0..e.count {
            let line = lines.next().ok_or_else(|| {
                read_err(
                    source,
                    format!(
                        "the body ends at {} row {row} (the header declares {})",
                        e.name, e.count
                    ),
                )
            })?;
            if ei != vi {
                continue;
            }
            let mut values = Vec::with_capacity(e.properties.len());
            let mut words = line.split_whitespace();
            for p in &e.properties {
                let mut next = |what: &str, t: PlyType| -> Result<f64, CloudReadError> {
                    let w = words.next().ok_or_else(|| {
                        read_err(source, format!("vertex {row}: missing value of {what}"))
                    })?;
                    // A `float` is read as the f32 it denotes (as the binary encoding is).
                    let v = if t == PlyType::F32 {
                        w.parse::<f32>().map(f64::from)
                    } else {
                        w.parse::<f64>()
                    };
                    v.map_err(|_| {
                        read_err(
                            source,
                            format!("vertex {row}: {what} = {w:?} is not a number"),
                        )
                    })
                };
                match p {
                    PlyProperty::Scalar(n, t) => values.push(next(n, *t)?),
                    PlyProperty::List(n, ct, vt) => {
                        let k = next(n, *ct)? as usize;
                        for _ in 0..k {
                            next(n, *vt)?;
                        }
                        values.push(f64::NAN);
                    }
                }
            }
            let (p, c) = vertex_from(&values, cols);
            out.points.push(p);
            if let (Some(cs), Some(c)) = (&mut out.colors, c) {
                cs.push(c);
            }
        }
    }
    Ok(out)
}

fn parse_binary_body(
    body: &[u8],
    elements: &[PlyElement],
    vi: usize,
    cols: &VertexColumns,
    source: &str,
) -> Result<RawCloud, CloudReadError> {
    let mut at = 0usize;
    let short = |e: &PlyElement, row: usize| {
        read_err(
            source,
            format!(
                "the binary body ends inside {} {row} (the header declares {})",
                e.name, e.count
            ),
        )
    };
    let mut out = RawCloud::default();
    for (ei, e) in elements.iter().enumerate().take(vi + 1) {
        let fixed: Option<usize> = e
            .properties
            .iter()
            .map(|p| match p {
                PlyProperty::Scalar(_, t) => Some(t.size()),
                PlyProperty::List(..) => None,
            })
            .sum();
        if ei == vi {
            out.points.reserve(e.count.min(body.len()));
            if cols.rgb.is_some() {
                out.colors = Some(Vec::with_capacity(e.count.min(body.len())));
            }
        }
        for row in 0..e.count {
            if ei != vi
                && let Some(n) = fixed
            {
                at = at
                    .checked_add(n)
                    .filter(|&a| a <= body.len())
                    .ok_or_else(|| short(e, row))?;
                continue;
            }
            let mut values = Vec::with_capacity(e.properties.len());
            for p in &e.properties {
                match p {
                    PlyProperty::Scalar(_, t) => {
                        let b = body.get(at..at + t.size()).ok_or_else(|| short(e, row))?;
                        values.push(t.read_le(b));
                        at += t.size();
                    }
                    PlyProperty::List(_, ct, vt) => {
                        let b = body.get(at..at + ct.size()).ok_or_else(|| short(e, row))?;
                        let k = ct.read_le(b) as usize;
                        at += ct.size();
                        at = k
                            .checked_mul(vt.size())
                            .and_then(|n| at.checked_add(n))
                            .filter(|&a| a <= body.len())
                            .ok_or_else(|| short(e, row))?;
                        values.push(f64::NAN);
                    }
                }
            }
            if ei == vi {
                let (p, c) = vertex_from(&values, cols);
                out.points.push(p);
                if let (Some(cs), Some(c)) = (&mut out.colors, c) {
                    cs.push(c);
                }
            }
        }
    }
    Ok(out)
}

/// Foxglove's `NumericType`.
fn foxglove_type_size(t: u64) -> Option<usize> {
    Some(match t {
        1 | 2 => 1,
        3 | 4 => 2,
        5..=7 => 4,
        8 => 8,
        _ => return None,
    })
}

fn foxglove_read(t: u64, b: &[u8]) -> f64 {
    match t {
        1 => f64::from(b[0]),
        2 => f64::from(b[0] as i8),
        3 => f64::from(u16::from_le_bytes([b[0], b[1]])),
        4 => f64::from(i16::from_le_bytes([b[0], b[1]])),
        5 => f64::from(u32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        6 => f64::from(i32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        7 => f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]])),
        _ => f64::from_le_bytes(b[..8].try_into().expect("8 bytes")),
    }
}

/// Decodes the `index`-th `foxglove.PointCloud` message on `topic` (or on the one topic with
/// that schema when `topic` is `None`) of an MCAP file's bytes.
///
/// # Errors
/// [`CloudReadError`] naming `source`: not MCAP, no such topic or message (the error lists
/// the point-cloud topics), several point-cloud topics and no `topic`, a message that is not
/// JSON, or fields without `x, y, z` of a float type.
pub fn decode_mcap_cloud(
    bytes: &[u8],
    source: &str,
    topic: Option<&str>,
    index: usize,
) -> Result<RawCloud, CloudReadError> {
    let stream = mcap::MessageStream::new(bytes)
        .map_err(|e| read_err(source, format!("not a readable MCAP file: {e}")))?;
    let schema = Schema::PointCloud.name();
    let mut topics: Vec<String> = Vec::new();
    let mut messages: Vec<(String, String, Vec<u8>)> = Vec::new();
    for m in stream {
        let m = m.map_err(|e| read_err(source, format!("a corrupt MCAP record: {e}")))?;
        let is_cloud = m.channel.schema.as_ref().is_some_and(|s| s.name == schema);
        if !is_cloud {
            continue;
        }
        if !topics.contains(&m.channel.topic) {
            topics.push(m.channel.topic.clone());
        }
        if topic.is_none_or(|t| t == m.channel.topic) {
            messages.push((
                m.channel.topic.clone(),
                m.channel.message_encoding.clone(),
                m.data.into_owned(),
            ));
        }
    }
    if topics.is_empty() {
        return Err(read_err(
            source,
            format!("no {schema} message in the file (expected one on some topic)"),
        ));
    }
    let chosen = match topic {
        Some(t) => t.to_string(),
        None if topics.len() == 1 => topics[0].clone(),
        None => {
            return Err(read_err(
                source,
                format!(
                    "{} topics carry {schema} messages ({}): choose one with --scene-topic / \
                     --grasp-topic",
                    topics.len(),
                    topics.join(", ")
                ),
            ));
        }
    };
    let on_topic: Vec<&(String, String, Vec<u8>)> =
        messages.iter().filter(|(t, ..)| *t == chosen).collect();
    if on_topic.is_empty() {
        return Err(read_err(
            source,
            format!(
                "no {schema} message on topic {chosen} (the file has them on {})",
                topics.join(", ")
            ),
        ));
    }
    let (_, encoding, data) = on_topic.get(index).ok_or_else(|| {
        read_err(
            source,
            format!(
                "topic {chosen} has {} {schema} messages; message {index} does not exist",
                on_topic.len()
            ),
        )
    })?;
    let what = format!("message {index} on topic {chosen}");
    if encoding != "json" {
        return Err(read_err(
            source,
            format!("{what} is {encoding:?}-encoded (only JSON-encoded {schema} is read)"),
        ));
    }
    decode_cloud_json(data, source, &what)
}

fn decode_cloud_json(data: &[u8], source: &str, what: &str) -> Result<RawCloud, CloudReadError> {
    let v: serde_json::Value = serde_json::from_slice(data)
        .map_err(|e| read_err(source, format!("{what} is not JSON: {e}")))?;
    let bad = |p: String| read_err(source, format!("{what}: {p}"));
    let stride = v["point_stride"]
        .as_u64()
        .filter(|&s| s > 0)
        .ok_or_else(|| bad("no positive point_stride".into()))? as usize;
    let fields = v["fields"]
        .as_array()
        .ok_or_else(|| bad("no fields array".into()))?;
    let mut col: [Option<(usize, u64)>; 6] = [None; 6];
    const NAMES: [&str; 6] = ["x", "y", "z", "red", "green", "blue"];
    for f in fields {
        let name = f["name"].as_str().unwrap_or_default();
        if let Some(k) = NAMES.iter().position(|n| *n == name) {
            let off = f["offset"]
                .as_u64()
                .ok_or_else(|| bad(format!("field {name} has no offset")))?
                as usize;
            let t = f["type"].as_u64().unwrap_or(0);
            let size =
                foxglove_type_size(t).ok_or_else(|| bad(format!("field {name} has type {t}")))?;
            if k < 3 && !(t == 7 || t == 8) {
                return Err(bad(format!(
                    "field {name} has type {t} (expected 7 FLOAT32 or 8 FLOAT64, in metres)"
                )));
            }
            if off + size > stride {
                return Err(bad(format!(
                    "field {name} at offset {off} does not fit the point stride {stride}"
                )));
            }
            col[k] = Some((off, t));
        }
    }
    let mut xyz = [(0usize, 0u64); 3];
    for k in 0..3 {
        xyz[k] = col[k].ok_or_else(|| bad(format!("no field {} (expected x, y, z)", NAMES[k])))?;
    }
    let rgb = match [col[3], col[4], col[5]] {
        [Some(r), Some(g), Some(b)] => Some([r, g, b]),
        [None, None, None] => None,
        _ => return Err(bad("some of red, green, blue but not all three".into())),
    };
    let bytes = base64::engine::general_purpose::STANDARD
        .decode(v["data"].as_str().unwrap_or_default())
        .map_err(|e| bad(format!("data is not base64: {e}")))?;
    if bytes.len() % stride != 0 {
        return Err(bad(format!(
            "data has {} bytes, not a multiple of the point stride {stride}",
            bytes.len()
        )));
    }
    let pose = &v["pose"];
    let num = |x: &serde_json::Value, d: f64| x.as_f64().unwrap_or(d);
    let (p, o) = (&pose["position"], &pose["orientation"]);
    let q = Quaternion::new(
        num(&o["w"], 1.0),
        num(&o["x"], 0.0),
        num(&o["y"], 0.0),
        num(&o["z"], 0.0),
    );
    if !(q.norm() > 0.5 && q.norm() < 1.5) {
        return Err(bad(format!(
            "the pose's orientation has norm {} (expected a unit quaternion)",
            q.norm()
        )));
    }
    let iso = Isometry3::from_parts(
        Translation3::new(num(&p["x"], 0.0), num(&p["y"], 0.0), num(&p["z"], 0.0)),
        UnitQuaternion::from_quaternion(q),
    );
    let n = bytes.len() / stride;
    let mut out = RawCloud {
        points: Vec::with_capacity(n),
        colors: rgb.map(|_| Vec::with_capacity(n)),
    };
    for rec in bytes.chunks_exact(stride) {
        let x = xyz.map(|(o, t)| foxglove_read(t, &rec[o..]));
        let w = iso * Point3::new(x[0], x[1], x[2]);
        out.points.push([w.x, w.y, w.z]);
        if let (Some(cs), Some(rgb)) = (&mut out.colors, rgb) {
            cs.push(rgb.map(|(o, t)| {
                let c = foxglove_read(t, &rec[o..]);
                if t == 7 || t == 8 {
                    c as f32
                } else {
                    (c / 255.0) as f32
                }
            }));
        }
    }
    Ok(out)
}

/// The region a cloud must lie in for the models (metres, in the cloud's frame): the crop the
/// models were trained behind.
#[derive(Debug, Clone, PartialEq)]
pub struct CloudLimits {
    /// Lower corner of the crop box.
    pub min: [f64; 3],
    /// Upper corner of the crop box.
    pub max: [f64; 3],
    /// The frame the coordinates are expected in (e.g. `"world"`, `"TCP"`), for messages.
    pub frame: String,
    /// A cloud whose largest bounding-box side is more than this many times the crop box's
    /// largest side is reported as being in the wrong units ([`UNITS_RATIO`] by default).
    pub units_ratio: f64,
}

/// Default of [`CloudLimits::units_ratio`]: 30× the crop box. A cloud in centimetres is about
/// 100× its metre size, one in millimetres 1000×; a metre cloud of a whole room around a
/// 0.8 m workspace stays below 30×.
pub const UNITS_RATIO: f64 = 30.0;

impl CloudLimits {
    /// The limits of a crop box in `frame`, with the default units ratio.
    pub fn new(min: [f64; 3], max: [f64; 3], frame: &str) -> Self {
        Self {
            min,
            max,
            frame: frame.to_string(),
            units_ratio: UNITS_RATIO,
        }
    }

    /// The intersection with the box `[min, max]` (an empty intersection keeps a zero-size
    /// box, which no point lies in unless on its boundary).
    pub fn intersect(&self, min: [f64; 3], max: [f64; 3]) -> Self {
        let mut out = self.clone();
        for a in 0..3 {
            out.min[a] = out.min[a].max(min[a]);
            out.max[a] = out.max[a].min(max[a]).max(out.min[a]);
        }
        out
    }

    fn contains(&self, p: &[f64; 3]) -> bool {
        (0..3).all(|a| self.min[a] <= p[a] && p[a] <= self.max[a])
    }

    fn largest_side(&self) -> f64 {
        (0..3)
            .map(|a| self.max[a] - self.min[a])
            .fold(0.0, f64::max)
    }

    fn describe(&self) -> String {
        format!(
            "x in [{:.3}, {:.3}], y in [{:.3}, {:.3}], z in [{:.3}, {:.3}] m ({} frame)",
            self.min[0],
            self.max[0],
            self.min[1],
            self.max[1],
            self.min[2],
            self.max[2],
            self.frame
        )
    }
}

/// Why a cloud was refused by [`check_cloud`]. Every message starts with the source (the file
/// or request field) and says what was expected.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CloudCheckError {
    /// No points at all.
    #[error("{source_name}: the {what} is empty (expected at least one point, in metres)")]
    Empty {
        /// The file or field.
        source_name: String,
        /// Which cloud (`"scene cloud"`, `"grasp cloud"`).
        what: String,
    },
    /// A NaN or infinite coordinate.
    #[error(
        "{source_name}: point {index} of the {what} has a non-finite coordinate {value:?} \
         (expected finite metres; drop invalid depth pixels before sending the cloud)"
    )]
    NonFinite {
        /// The file or field.
        source_name: String,
        /// Which cloud.
        what: String,
        /// Point index.
        index: usize,
        /// The point.
        value: [f64; 3],
    },
    /// A colour count or value that is wrong.
    #[error("{source_name}: the {what}'s colours: {problem}")]
    Colors {
        /// The file or field.
        source_name: String,
        /// Which cloud.
        what: String,
        /// What is wrong.
        problem: String,
    },
    /// The cloud is far larger than the crop region: probably not metres.
    #[error(
        "{source_name}: the {what} spans {extent:.3} units, {ratio:.0}x the {side:.3} m region \
         the models were trained on: it looks like {unit}; give coordinates in metres (divide \
         by {divisor})"
    )]
    Units {
        /// The file or field.
        source_name: String,
        /// Which cloud.
        what: String,
        /// The cloud's largest bounding-box side.
        extent: f64,
        /// The crop box's largest side (metres).
        side: f64,
        /// `extent / side`.
        ratio: f64,
        /// `"centimetres"` or `"millimetres"`.
        unit: &'static str,
        /// 100 or 1000.
        divisor: u32,
    },
    /// No point is inside the crop region.
    #[error(
        "{source_name}: none of the {points} points of the {what} lies in the region the \
         models crop to ({region}); the cloud spans {bounds} (expected metres in that frame)"
    )]
    NothingInCrop {
        /// The file or field.
        source_name: String,
        /// Which cloud.
        what: String,
        /// How many points the cloud has.
        points: usize,
        /// The crop box, in words.
        region: String,
        /// The cloud's bounding box, in words.
        bounds: String,
    },
}

impl CloudCheckError {
    /// A short stable code of the error kind (`empty`, `non_finite`, `colors`, `units`,
    /// `nothing_in_crop`), for machine-readable responses.
    pub fn code(&self) -> &'static str {
        match self {
            Self::Empty { .. } => "empty",
            Self::NonFinite { .. } => "non_finite",
            Self::Colors { .. } => "colors",
            Self::Units { .. } => "units",
            Self::NothingInCrop { .. } => "nothing_in_crop",
        }
    }
}

/// A cloud that passed [`check_cloud`].
#[derive(Debug, Clone, PartialEq)]
pub struct CheckedCloud {
    /// The points inside the crop region (colours grey 0.5 when the source had none).
    pub cloud: PointCloud,
    /// Points in the input.
    pub input_points: usize,
}

/// Checks a user's cloud before it reaches a model, and crops it to `limits`.
///
/// In order: at least one point; every coordinate finite; one colour per point, each channel
/// in `[0, 1]`; the cloud's largest bounding-box side at most `limits.units_ratio` times the
/// crop box's (else [`CloudCheckError::Units`]: below about 316× reads as centimetres,
/// above as millimetres); at least one point inside the crop box. `source` names the file or field and
/// `what` the cloud (`"scene cloud"`) in the messages. Points are rounded to `f32`.
///
/// # Errors
/// [`CloudCheckError`], naming `source`.
pub fn check_cloud(
    raw: &RawCloud,
    source: &str,
    what: &str,
    limits: &CloudLimits,
) -> Result<CheckedCloud, CloudCheckError> {
    let (s, w) = (source.to_string(), what.to_string());
    if raw.points.is_empty() {
        return Err(CloudCheckError::Empty {
            source_name: s,
            what: w,
        });
    }
    for (index, p) in raw.points.iter().enumerate() {
        // A coordinate finite in f64 but beyond f32's range would become infinite.
        if !p
            .iter()
            .all(|v| v.is_finite() && v.abs() < f64::from(f32::MAX))
        {
            return Err(CloudCheckError::NonFinite {
                source_name: s,
                what: w,
                index,
                value: *p,
            });
        }
    }
    if let Some(c) = &raw.colors {
        if c.len() != raw.points.len() {
            return Err(CloudCheckError::Colors {
                source_name: s,
                what: w,
                problem: format!(
                    "{} colours for {} points (expected one per point)",
                    c.len(),
                    raw.points.len()
                ),
            });
        }
        for (i, rgb) in c.iter().enumerate() {
            if !rgb.iter().all(|v| (0.0..=1.0).contains(v)) {
                return Err(CloudCheckError::Colors {
                    source_name: s,
                    what: w,
                    problem: format!(
                        "point {i} has colour {rgb:?} (expected channels in [0, 1]; divide \
                         0-255 colours by 255)"
                    ),
                });
            }
        }
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in &raw.points {
        for a in 0..3 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    let extent = (0..3).map(|a| hi[a] - lo[a]).fold(0.0, f64::max);
    let side = limits.largest_side();
    if side > 0.0 && extent > limits.units_ratio * side {
        let ratio = extent / side;
        // Between the two: closer (in log scale) to 100x than to 1000x.
        let (unit, divisor) = if ratio < 100.0 * 10f64.sqrt() {
            ("centimetres", 100)
        } else {
            ("millimetres", 1000)
        };
        return Err(CloudCheckError::Units {
            source_name: s,
            what: w,
            extent,
            side,
            ratio,
            unit,
            divisor,
        });
    }
    let mut points = Vec::new();
    let mut colors = Vec::new();
    for (i, p) in raw.points.iter().enumerate() {
        if limits.contains(p) {
            points.push(Point3::new(p[0] as f32, p[1] as f32, p[2] as f32));
            colors.push(raw.colors.as_ref().map_or([0.5; 3], |c| c[i]));
        }
    }
    if points.is_empty() {
        return Err(CloudCheckError::NothingInCrop {
            source_name: s,
            what: w,
            points: raw.points.len(),
            region: limits.describe(),
            bounds: format!(
                "x in [{:.3}, {:.3}], y in [{:.3}, {:.3}], z in [{:.3}, {:.3}]",
                lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]
            ),
        });
    }
    let cloud = PointCloud::try_new(points, colors, None)
        .expect("finite positions and colours in [0, 1] were checked");
    Ok(CheckedCloud {
        cloud,
        input_points: raw.points.len(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ply::{PlyFormat, write_ply_to};

    fn limits() -> CloudLimits {
        CloudLimits::new([-0.4, -0.4, -0.02], [0.4, 0.4, 0.6], "world")
    }

    fn raw(points: Vec<[f64; 3]>) -> RawCloud {
        RawCloud {
            points,
            colors: None,
        }
    }

    #[test]
    fn ply_round_trip_both_encodings() {
        let cloud = PointCloud::try_new(
            vec![Point3::new(0.1, -0.2, 0.3), Point3::new(0.0, 0.25, 1e-3)],
            vec![[0.0, 0.5, 1.0], [1.0, 0.2, 0.0]],
            None,
        )
        .unwrap();
        for f in [PlyFormat::Ascii, PlyFormat::BinaryLittleEndian] {
            let mut bytes = Vec::new();
            write_ply_to(&mut bytes, &cloud, f).unwrap();
            let r = parse_ply(&bytes, "c.ply").unwrap();
            let expect: Vec<[f64; 3]> = cloud
                .points()
                .iter()
                .map(|p| [p.x, p.y, p.z].map(f64::from))
                .collect();
            assert_eq!(r.points, expect, "{f:?}");
            let c = r.colors.unwrap();
            assert_eq!(c[0], [0.0, 128.0 / 255.0, 1.0]);
            assert_eq!(c[1], [1.0, 51.0 / 255.0, 0.0]);
        }
    }

    #[test]
    fn ply_double_float_colours_faces_and_errors() {
        let mut b = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty double x\n\
property double y\nproperty double z\nproperty float red\nproperty float green\n\
property float blue\nproperty float nx\nelement face 1\nproperty list uchar int vertex_indices\n\
end_header\n"
            .to_vec();
        for (p, c) in [
            ([0.1f64, 0.2, 0.3], [0.25f32, 0.5, 0.75]),
            ([1.0, 2.0, 3.0], [0.0; 3]),
        ] {
            for v in p {
                b.extend_from_slice(&v.to_le_bytes());
            }
            for v in c {
                b.extend_from_slice(&v.to_le_bytes());
            }
            b.extend_from_slice(&7.0f32.to_le_bytes());
        }
        b.extend_from_slice(&[3, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0]);
        let r = parse_ply(&b, "d.ply").unwrap();
        assert_eq!(r.points, vec![[0.1, 0.2, 0.3], [1.0, 2.0, 3.0]]);
        assert_eq!(r.colors.unwrap()[0], [0.25, 0.5, 0.75]);
        let truncated = &b[..b.len() - 30];
        let e = parse_ply(truncated, "d.ply").unwrap_err().to_string();
        assert!(e.starts_with("d.ply: ") && e.contains("vertex 1"), "{e}");
        let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty int x\nproperty int y\n\
                    property int z\nend_header\n1 2 3\n";
        let e = parse_ply(text.as_bytes(), "i.ply").unwrap_err().to_string();
        assert!(e.contains("integer type"), "{e}");
        let text = "ply\nformat binary_big_endian 1.0\nelement vertex 0\nend_header\n";
        assert!(
            parse_ply(text.as_bytes(), "b.ply")
                .unwrap_err()
                .to_string()
                .contains("big_endian")
        );
        assert!(parse_ply(b"hello", "h.ply").is_err());
    }

    #[test]
    fn mcap_cloud_with_pose_and_topics() {
        let mut buf = std::io::Cursor::new(Vec::new());
        let mut w = crate::foxglove::FoxgloveWriter::new(&mut buf).unwrap();
        w.add_channel("/a", Some(Schema::PointCloud)).unwrap();
        w.add_channel("/b", Some(Schema::PointCloud)).unwrap();
        let mut msg = crate::foxglove::json::point_cloud(
            0.0,
            "world",
            [[0.1f32, 0.0, 0.0, 1.0, 0.0, 0.0]].into_iter(),
        );
        msg["pose"]["position"]["z"] = serde_json::json!(0.5);
        w.log("/a", 0.0, msg.to_string().as_bytes()).unwrap();
        let two = crate::foxglove::json::point_cloud(
            0.0,
            "world",
            [[0.0f32; 6], [0.2, 0.0, 0.0, 0.0, 0.0, 1.0]].into_iter(),
        );
        w.log("/b", 0.0, two.to_string().as_bytes()).unwrap();
        w.finish().unwrap();
        let bytes = buf.into_inner();
        let e = decode_mcap_cloud(&bytes, "s.mcap", None, 0)
            .unwrap_err()
            .to_string();
        assert!(e.contains("/a, /b"), "{e}");
        let a = decode_mcap_cloud(&bytes, "s.mcap", Some("/a"), 0).unwrap();
        assert!((a.points[0][0] - 0.1).abs() < 1e-7 && a.points[0][2] == 0.5);
        assert_eq!(a.colors.unwrap()[0], [1.0, 0.0, 0.0]);
        assert_eq!(
            decode_mcap_cloud(&bytes, "s.mcap", Some("/b"), 0)
                .unwrap()
                .points
                .len(),
            2
        );
        assert!(decode_mcap_cloud(&bytes, "s.mcap", Some("/b"), 1).is_err());
        assert!(decode_mcap_cloud(&bytes, "s.mcap", Some("/c"), 0).is_err());
    }

    #[test]
    fn checks_name_the_source_and_the_problem() {
        let l = limits();
        let e = check_cloud(&raw(vec![]), "s.ply", "scene cloud", &l).unwrap_err();
        assert_eq!(e.code(), "empty");
        assert!(e.to_string().starts_with("s.ply: the scene cloud is empty"));
        let e = check_cloud(
            &raw(vec![[0.0; 3], [f64::NAN, 0.0, 0.0]]),
            "s.ply",
            "scene cloud",
            &l,
        )
        .unwrap_err();
        assert_eq!(e.code(), "non_finite");
        assert!(e.to_string().contains("point 1"), "{e}");
        // A 0.8 m scene in centimetres and in millimetres.
        let cm = raw(vec![[-40.0, -40.0, 0.0], [40.0, 40.0, 30.0]]);
        let e = check_cloud(&cm, "s.ply", "scene cloud", &l)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("centimetres") && e.contains("divide by 100"),
            "{e}"
        );
        let mm = raw(vec![[-400.0, -400.0, 0.0], [400.0, 400.0, 300.0]]);
        let e = check_cloud(&mm, "s.ply", "scene cloud", &l)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("millimetres") && e.contains("divide by 1000"),
            "{e}"
        );
        let off = raw(vec![[2.0, 2.0, 2.0], [2.1, 2.0, 2.0]]);
        let e = check_cloud(&off, "s.ply", "scene cloud", &l).unwrap_err();
        assert_eq!(e.code(), "nothing_in_crop");
        assert!(e.to_string().contains("none of the 2 points"), "{e}");
        let bad_rgb = RawCloud {
            points: vec![[0.0; 3]],
            colors: Some(vec![[0.0, 2.0, 0.0]]),
        };
        assert_eq!(
            check_cloud(&bad_rgb, "s", "scene cloud", &l)
                .unwrap_err()
                .code(),
            "colors"
        );
        // A good cloud keeps the points inside the crop, grey without colours.
        let ok = check_cloud(
            &raw(vec![[0.1, 0.0, 0.1], [3.0, 0.0, 0.0]]),
            "s.ply",
            "scene cloud",
            &l,
        )
        .unwrap();
        assert_eq!((ok.cloud.len(), ok.input_points), (1, 2));
        assert_eq!(ok.cloud.colors()[0], [0.5; 3]);
    }
}
