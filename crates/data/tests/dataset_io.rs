//! MCAP dataset files: exact round trip, determinism, and errors for bad files.

mod common;

use std::collections::BTreeMap;
use std::fs;
use std::io::Cursor;
use std::path::Path;

use edf_data::mcap_io::{DATASET_METADATA, DEMO_METADATA, TOPICS};
use edf_data::{
    Compression, Location, ReadError, ReadProblem, WriteError, WriteOptions, decode_dataset,
    encode_dataset, read_dataset, write_dataset,
};
use mcap::records::{MessageHeader, Metadata};

fn options(compression: Compression) -> WriteOptions {
    WriteOptions { compression }
}

fn encode(d: &edf_data::Dataset, compression: Compression) -> Vec<u8> {
    let mut buf = Cursor::new(Vec::new());
    encode_dataset(&mut buf, d, &options(compression)).unwrap();
    buf.into_inner()
}

#[test]
fn round_trip_is_bit_exact_for_every_compression() {
    let dir = common::scratch_dir("round_trip");
    let d = common::dataset(1, 3, 200);
    for c in [Compression::None, Compression::Lz4, Compression::Zstd] {
        let path = dir.join(format!("{c:?}.mcap"));
        write_dataset(&path, &d, &options(c)).unwrap();
        let back = read_dataset(&path).unwrap();
        assert_eq!(back, d, "{c:?}");
        assert_eq!(common::bits(&back), common::bits(&d), "{c:?}");
        // Labels, modes and extras came back too.
        assert!(back.demos[0].pick.scene_cloud().labels().is_some());
        assert_eq!(
            back.demos[0].pick.modes().len(),
            d.demos[0].pick.target_poses().len()
        );
        assert!(back.demos[1].pick.modes().is_empty());
        assert_eq!(back.demos[2].meta.seed, u64::MAX - 2);
    }
    // Negative zero and a subnormal survive (PartialEq alone would not notice -0.0 vs 0.0).
    let p0 = d.demos[0].pick.scene_cloud().points()[0];
    assert_eq!(p0.x.to_bits(), (-0.0f32).to_bits());
}

#[test]
fn empty_dataset_round_trips() {
    let d = edf_data::Dataset::default();
    assert_eq!(
        decode_dataset(&encode(&d, Compression::Zstd), Path::new("mem")).unwrap(),
        d
    );
}

#[test]
fn same_records_give_byte_identical_files() {
    let dir = common::scratch_dir("determinism");
    let d = common::dataset(2, 2, 300);
    let a = dir.join("a.mcap");
    let b = dir.join("b.mcap");
    write_dataset(&a, &d, &WriteOptions::default()).unwrap();
    write_dataset(&b, &common::dataset(2, 2, 300), &WriteOptions::default()).unwrap();
    let bytes = fs::read(&a).unwrap();
    assert_eq!(bytes, fs::read(&b).unwrap());
    // Read then write again: the same bytes.
    let c = dir.join("c.mcap");
    write_dataset(&c, &read_dataset(&a).unwrap(), &WriteOptions::default()).unwrap();
    assert_eq!(bytes, fs::read(&c).unwrap());
    // And no temporary files are left behind.
    let names: Vec<_> = fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().into_string().unwrap())
        .collect();
    assert_eq!(names.len(), 3, "{names:?}");
}

#[test]
fn file_is_readable_as_foxglove_json() {
    // Channels, schemas and a message body, read with the plain mcap reader.
    let d = common::dataset(3, 1, 10);
    let bytes = encode(&d, Compression::None);
    let mut topics = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().unwrap();
        assert_eq!(schema.encoding, "jsonschema");
        assert_eq!(m.channel.message_encoding, "json");
        let schema_json: serde_json::Value = serde_json::from_slice(&schema.data).unwrap();
        assert_eq!(schema_json["title"], schema.name.as_str());
        let body: serde_json::Value = serde_json::from_slice(&m.data).unwrap();
        if m.channel.topic == "/pick/scene_cloud" {
            assert_eq!(schema.name, "foxglove.PointCloud");
            assert_eq!(body["frame_id"], "world");
            let names: Vec<_> = body["fields"]
                .as_array()
                .unwrap()
                .iter()
                .map(|f| f["name"].as_str().unwrap().to_string())
                .collect();
            assert_eq!(
                names,
                ["x", "y", "z", "red", "green", "blue", "alpha", "label"]
            );
            assert_eq!(body["point_stride"], 30);
            assert_eq!(body["fields"][7]["type"], 3);
        }
        if m.channel.topic == "/tf" {
            assert_eq!(schema.name, "foxglove.FrameTransform");
            assert_eq!(body["parent_frame_id"], "world");
        }
        *topics.entry(m.channel.topic.clone()).or_insert(0) += 1;
    }
    let expected: BTreeMap<String, i32> = TOPICS
        .iter()
        .map(|t| (t.to_string(), if *t == "/tf" { 2 } else { 1 }))
        .collect();
    assert_eq!(topics, expected);
    let summary = mcap::Summary::read(&bytes).unwrap().unwrap();
    let names: Vec<_> = summary
        .metadata_indexes
        .iter()
        .map(|m| m.name.as_str())
        .collect();
    assert_eq!(names, [DATASET_METADATA, DEMO_METADATA]);
}

fn read_err(path: &Path) -> ReadError {
    read_dataset(path).expect_err("reading should fail")
}

#[test]
fn missing_file_names_the_file() {
    let path = common::scratch_dir("missing").join("nope.mcap");
    let e = read_err(&path);
    assert!(matches!(*e.problem, ReadProblem::Io(_)), "{e}");
    assert_eq!(e.location, Location::File);
    assert!(e.to_string().contains("nope.mcap"), "{e}");
}

#[test]
fn non_mcap_file_is_rejected() {
    let dir = common::scratch_dir("non_mcap");
    for (name, content) in [
        ("text.mcap", b"ply\nformat ascii 1.0\n".as_slice()),
        ("empty.mcap", b"".as_slice()),
    ] {
        let path = dir.join(name);
        fs::write(&path, content).unwrap();
        let e = read_err(&path);
        assert!(matches!(*e.problem, ReadProblem::NotMcap), "{e}");
        let msg = e.to_string();
        assert!(
            msg.contains(name) && msg.contains("expected the MCAP magic"),
            "{msg}"
        );
    }
}

#[test]
fn truncated_file_names_the_record() {
    let dir = common::scratch_dir("truncated");
    let d = common::dataset(4, 2, 500);
    let full = encode(&d, Compression::Zstd);
    for cut in [full.len() - 1, full.len() - 9, full.len() / 2, 20] {
        let path = dir.join(format!("cut{cut}.mcap"));
        fs::write(&path, &full[..cut]).unwrap();
        let e = read_err(&path);
        let msg = e.to_string();
        assert!(msg.contains(&format!("cut{cut}.mcap")), "{msg}");
        match (&e.location, &*e.problem) {
            (Location::Unreadable { index, after }, ReadProblem::Mcap(_)) => {
                assert!(
                    msg.contains(&format!("record {index} (unreadable, after {after})")),
                    "{msg}"
                );
                assert!(msg.contains("expected an intact MCAP file"), "{msg}");
            }
            other => panic!("cut at {cut}: unexpected {other:?}: {msg}"),
        }
    }
}

#[test]
fn foreign_mcap_is_rejected() {
    // A ROS 2 style file: other schema, no edf-data metadata.
    let mut buf = Cursor::new(Vec::new());
    {
        let mut w = mcap::WriteOptions::new()
            .compression(None)
            .create(&mut buf)
            .unwrap();
        let schema = w
            .add_schema("sensor_msgs/msg/PointCloud2", "ros2msg", b"uint32 height")
            .unwrap();
        let ch = w
            .add_channel(schema, "/points", "cdr", &BTreeMap::new())
            .unwrap();
        w.write_to_known_channel(
            &MessageHeader {
                channel_id: ch,
                sequence: 0,
                log_time: 0,
                publish_time: 0,
            },
            &[0, 1, 2, 3],
        )
        .unwrap();
        w.finish().unwrap();
    }
    let e = decode_dataset(buf.get_ref(), Path::new("ros.mcap")).unwrap_err();
    assert!(matches!(*e.problem, ReadProblem::NoDatasetHeader), "{e}");
    assert!(
        matches!(e.location, Location::Record { kind: "Schema", .. }),
        "{e}"
    );
    let msg = e.to_string();
    assert!(
        msg.starts_with("ros.mcap: record ") && msg.contains("edf-data.dataset"),
        "{msg}"
    );

    // Our header, but a foreign schema afterwards.
    let mut buf = Cursor::new(Vec::new());
    {
        let mut w = mcap::WriteOptions::new().create(&mut buf).unwrap();
        w.write_metadata(&dataset_header(0)).unwrap();
        w.add_schema("sensor_msgs/msg/PointCloud2", "ros2msg", b"uint32 height")
            .unwrap();
        w.finish().unwrap();
    }
    let e = decode_dataset(buf.get_ref(), Path::new("mixed.mcap")).unwrap_err();
    match &*e.problem {
        ReadProblem::ForeignSchema { name, .. } => assert_eq!(name, "sensor_msgs/msg/PointCloud2"),
        other => panic!("{other:?}"),
    }

    // Foxglove's SceneUpdate is a schema of replays and logs, never of a dataset.
    let mut buf = Cursor::new(Vec::new());
    {
        let mut w = mcap::WriteOptions::new().create(&mut buf).unwrap();
        w.write_metadata(&dataset_header(0)).unwrap();
        let s = edf_data::foxglove::Schema::SceneUpdate;
        w.add_schema(s.name(), "jsonschema", s.text()).unwrap();
        w.finish().unwrap();
    }
    let e = decode_dataset(buf.get_ref(), Path::new("scene.mcap")).unwrap_err();
    match &*e.problem {
        ReadProblem::ForeignSchema { name, encoding } => {
            assert_eq!(
                (name.as_str(), encoding.as_str()),
                ("foxglove.SceneUpdate", "jsonschema")
            )
        }
        other => panic!("{other:?}"),
    }

    // An MCAP with no records at all.
    let mut buf = Cursor::new(Vec::new());
    mcap::WriteOptions::new()
        .create(&mut buf)
        .unwrap()
        .finish()
        .unwrap();
    let e = decode_dataset(buf.get_ref(), Path::new("bare.mcap")).unwrap_err();
    assert!(
        matches!(*e.problem, ReadProblem::MissingDatasetHeader),
        "{e}"
    );
}

fn dataset_header(demos: u32) -> Metadata {
    let mut m = BTreeMap::new();
    m.insert("format".to_string(), "edf-data.dataset".to_string());
    m.insert("version".to_string(), "1".to_string());
    m.insert("name".to_string(), "x".to_string());
    m.insert("demos".to_string(), demos.to_string());
    Metadata {
        name: DATASET_METADATA.to_string(),
        metadata: m,
    }
}

/// Rewrites the messages of an encoded dataset through `edit` (topic, body) → body, keeping
/// everything else, so tests can plant one bad record in an otherwise valid file.
fn rewrite(bytes: &[u8], mut edit: impl FnMut(&str, Vec<u8>) -> Option<Vec<u8>>) -> Vec<u8> {
    let mut out = Cursor::new(Vec::new());
    {
        let mut w = mcap::WriteOptions::new()
            .compression(None)
            .create(&mut out)
            .unwrap();
        let mut channels = BTreeMap::new();
        for rec in mcap::read::ChunkFlattener::new(bytes).unwrap() {
            match rec.unwrap() {
                mcap::records::Record::Metadata(m) => w.write_metadata(&m).unwrap(),
                mcap::records::Record::Schema { header, data } => {
                    w.add_schema_with_id(header.id, &header.name, &header.encoding, &data)
                        .unwrap();
                }
                mcap::records::Record::Channel(c) => {
                    w.add_channel_with_id(
                        c.id,
                        c.schema_id,
                        &c.topic,
                        &c.message_encoding,
                        &c.metadata,
                    )
                    .unwrap();
                    channels.insert(c.id, c.topic);
                }
                mcap::records::Record::Message { header, data } => {
                    if let Some(body) = edit(&channels[&header.channel_id], data.into_owned()) {
                        w.write_to_known_channel(&header, &body).unwrap();
                    }
                }
                _ => {}
            }
        }
        w.finish().unwrap();
    }
    out.into_inner()
}

#[test]
fn rewrite_helper_preserves_a_valid_file() {
    let d = common::dataset(5, 2, 20);
    let bytes = rewrite(&encode(&d, Compression::Zstd), |_, b| Some(b));
    assert_eq!(decode_dataset(&bytes, Path::new("copy.mcap")).unwrap(), d);
}

fn edit_json(
    bytes: &[u8],
    topic: &'static str,
    f: impl Fn(&mut serde_json::Value),
) -> Result<edf_data::Dataset, ReadError> {
    let mut done = false;
    let edited = rewrite(bytes, |t, body| {
        if t == topic && !done {
            done = true;
            let mut v: serde_json::Value = serde_json::from_slice(&body).unwrap();
            f(&mut v);
            Some(serde_json::to_vec(&v).unwrap())
        } else {
            Some(body)
        }
    });
    decode_dataset(&edited, Path::new("edited.mcap"))
}

#[test]
fn bad_message_content_names_topic_message_and_expectation() {
    let d = common::dataset(6, 2, 20);
    let bytes = encode(&d, Compression::None);

    // Alpha other than one.
    let e = edit_json(&bytes, "/pick/grasp_cloud", |v| {
        use base64::Engine as _;
        let engine = base64::engine::general_purpose::STANDARD;
        let mut data = engine.decode(v["data"].as_str().unwrap()).unwrap();
        let stride = v["point_stride"].as_u64().unwrap() as usize;
        data[stride + 24..stride + 28].copy_from_slice(&0.5f32.to_le_bytes());
        v["data"] = engine.encode(&data).into();
    })
    .unwrap_err();
    assert!(
        matches!(*e.problem, ReadProblem::Alpha { index: 1, .. }),
        "{e}"
    );
    match &e.location {
        Location::Message { topic, demo, .. } => {
            assert_eq!((topic.as_str(), *demo), ("/pick/grasp_cloud", 0));
        }
        other => panic!("{other:?}"),
    }
    let msg = e.to_string();
    assert!(
        msg.contains("edited.mcap: record ") && msg.contains("topic /pick/grasp_cloud"),
        "{msg}"
    );
    assert!(msg.contains("expected 1"), "{msg}");

    // Colour out of range: the cloud's own validation, reported at the message.
    let e = edit_json(&bytes, "/place/scene_cloud", |v| {
        use base64::Engine as _;
        let engine = base64::engine::general_purpose::STANDARD;
        let mut data = engine.decode(v["data"].as_str().unwrap()).unwrap();
        data[12..16].copy_from_slice(&1.5f32.to_le_bytes());
        v["data"] = engine.encode(&data).into();
    })
    .unwrap_err();
    assert!(
        matches!(
            *e.problem,
            ReadProblem::Cloud(edf_data::CloudError::ColorOutOfRange {
                index: 0,
                channel: "red",
                ..
            })
        ),
        "{e}"
    );

    // An unknown point field.
    let e = edit_json(&bytes, "/pick/scene_cloud", |v| {
        v["fields"][3]["name"] = "intensity".into();
    })
    .unwrap_err();
    assert!(
        matches!(&*e.problem, ReadProblem::UnexpectedField { name } if name == "intensity"),
        "{e}"
    );

    // Wrong frame.
    let e = edit_json(&bytes, "/place/target_poses", |v| {
        v["frame_id"] = "map".into();
    })
    .unwrap_err();
    assert!(
        matches!(&*e.problem, ReadProblem::Frame { found, .. } if found == "map"),
        "{e}"
    );

    // A non-unit quaternion.
    let e = edit_json(&bytes, "/pick/target_poses", |v| {
        v["poses"][0]["orientation"]["w"] = 3.0.into();
    })
    .unwrap_err();
    assert!(
        matches!(*e.problem, ReadProblem::Pose { index: 0, .. }),
        "{e}"
    );

    // Not JSON of the schema.
    let e = edit_json(&bytes, "/pick/target_poses", |v| {
        *v = serde_json::json!({"hello": 1});
    })
    .unwrap_err();
    assert!(
        matches!(
            *e.problem,
            ReadProblem::Json {
                schema: "foxglove.PosesInFrame",
                ..
            }
        ),
        "{e}"
    );

    // /tf disagreeing with the first target pose.
    let e = edit_json(&bytes, "/tf", |v| {
        let x = v["translation"]["x"].as_f64().unwrap();
        v["translation"]["x"] = (x + 1e-9).into();
    })
    .unwrap_err();
    assert!(
        matches!(
            *e.problem,
            ReadProblem::TransformMismatch { frame: "pick_tcp" }
        ),
        "{e}"
    );
    assert_eq!(
        e.location,
        Location::Demo {
            demo: 0,
            part: "/tf".to_string()
        }
    );
}

#[test]
fn missing_message_names_demo_and_topic() {
    let d = common::dataset(7, 2, 20);
    let mut seen = 0;
    let bytes = rewrite(&encode(&d, Compression::Zstd), |t, body| {
        if t == "/place/grasp_cloud" {
            seen += 1;
            if seen == 2 {
                return None;
            }
        }
        Some(body)
    });
    let e = decode_dataset(&bytes, Path::new("gap.mcap")).unwrap_err();
    assert!(matches!(*e.problem, ReadProblem::MissingMessage), "{e}");
    assert_eq!(
        e.location,
        Location::Demo {
            demo: 1,
            part: "/place/grasp_cloud".to_string()
        }
    );
    assert_eq!(
        e.to_string(),
        "gap.mcap: demo 1, /place/grasp_cloud: no message (expected exactly one per demo)"
    );
}

#[test]
fn duplicate_message_is_rejected() {
    let d = common::dataset(8, 1, 20);
    let bytes = encode(&d, Compression::None);
    // Write every pick scene message twice.
    let mut out = Cursor::new(Vec::new());
    {
        let mut w = mcap::WriteOptions::new().create(&mut out).unwrap();
        let mut channels = BTreeMap::new();
        for rec in mcap::read::ChunkFlattener::new(&bytes).unwrap() {
            match rec.unwrap() {
                mcap::records::Record::Metadata(m) => w.write_metadata(&m).unwrap(),
                mcap::records::Record::Schema { header, data } => {
                    w.add_schema_with_id(header.id, &header.name, &header.encoding, &data)
                        .unwrap();
                }
                mcap::records::Record::Channel(c) => {
                    w.add_channel_with_id(
                        c.id,
                        c.schema_id,
                        &c.topic,
                        &c.message_encoding,
                        &c.metadata,
                    )
                    .unwrap();
                    channels.insert(c.id, c.topic);
                }
                mcap::records::Record::Message { header, data } => {
                    w.write_to_known_channel(&header, &data).unwrap();
                    if channels[&header.channel_id] == "/pick/scene_cloud" {
                        w.write_to_known_channel(&header, &data).unwrap();
                    }
                }
                _ => {}
            }
        }
        w.finish().unwrap();
    }
    let e = decode_dataset(out.get_ref(), Path::new("dup.mcap")).unwrap_err();
    assert!(matches!(*e.problem, ReadProblem::DuplicateMessage), "{e}");
    assert!(matches!(&e.location, Location::Message { topic, .. } if topic == "/pick/scene_cloud"));
}

#[test]
fn write_into_missing_directory_fails_cleanly() {
    let dir = common::scratch_dir("write_fail");
    let path = dir.join("no").join("such").join("dir.mcap");
    let e = write_dataset(&path, &common::dataset(9, 1, 5), &WriteOptions::default()).unwrap_err();
    assert!(
        matches!(
            e,
            WriteError::Io {
                action: "create temporary file",
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("dir.mcap"), "{e}");
    assert!(!path.exists());
}

#[test]
fn overwriting_replaces_the_whole_file() {
    let dir = common::scratch_dir("overwrite");
    let path = dir.join("d.mcap");
    write_dataset(&path, &common::dataset(10, 3, 50), &WriteOptions::default()).unwrap();
    let small = common::dataset(11, 1, 5);
    write_dataset(&path, &small, &WriteOptions::default()).unwrap();
    assert_eq!(read_dataset(&path).unwrap(), small);
}

#[test]
fn corrupted_bytes_are_detected() {
    let d = common::dataset(12, 2, 100);
    // A flipped byte in a metadata value (outside any chunk): the data section CRC.
    let mut bytes = encode(&d, Compression::Zstd);
    let at = bytes
        .windows(b"mug_on_hanger".len())
        .position(|w| w == b"mug_on_hanger")
        .expect("task name is stored verbatim");
    bytes[at] = b'b';
    let e = decode_dataset(&bytes, Path::new("flip.mcap")).unwrap_err();
    assert!(
        matches!(
            *e.problem,
            ReadProblem::Mcap(mcap::McapError::BadDataCrc { .. })
        ),
        "{e}"
    );

    // A flipped byte in the middle of the file, inside compressed chunk data.
    let mut bytes = encode(&d, Compression::Zstd);
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    let e = decode_dataset(&bytes, Path::new("flip2.mcap")).unwrap_err();
    assert!(matches!(*e.problem, ReadProblem::Mcap(_)), "{e}");
    assert!(matches!(e.location, Location::Unreadable { .. }), "{e}");

    // Bytes after the end magic.
    let mut bytes = encode(&d, Compression::None);
    bytes.extend_from_slice(b"junk");
    let e = decode_dataset(&bytes, Path::new("tail.mcap")).unwrap_err();
    assert!(matches!(*e.problem, ReadProblem::Mcap(_)), "{e}");
}
