#![allow(clippy::unwrap_used)] // tests
use super::*;
use diverwatch_proto::{KeyExpr, RECORDING_METADATA, Topic};
use diverwatch_recording::RecordingWriter;

fn heartbeat(t: i64) -> serde_json::Value {
    serde_json::json!({"header": {"robot": "auv1", "seq": 0, "capture_ns": t}, "stage": "x", "uptime_s": 0.0,
        "messages_in": 0, "messages_out": 0, "dropped": 0, "latency_ms_p50": 0.0})
}

/// 10 s of two channels at 10 Hz, synthetic.
fn recording(dir: &Path, name: &str) -> PathBuf {
    let path = dir.join(name);
    let mut w = RecordingWriter::create(&path, true).unwrap();
    let mut meta = BTreeMap::new();
    meta.insert("robot".to_string(), "auv1".to_string());
    meta.insert("synthetic".to_string(), "true".to_string());
    w.write_metadata(RECORDING_METADATA, meta).unwrap();
    for i in 0..100i64 {
        let t = 1_000_000_000 + i * 100_000_000;
        for stage in ["a", "b"] {
            w.write_key(&KeyExpr::new("auv1", Topic::Health { stage: stage.into() }), t, &heartbeat(t)).unwrap();
        }
    }
    w.finish().unwrap();
    path
}

#[test]
fn names_with_paths_or_odd_characters_are_refused() {
    for bad in ["../x.mcap", "a/b.mcap", ".hidden.mcap", "x.txt", ".mcap", "a..b.mcap", "a b.mcap", "x.mcap/", "%2e%2e.mcap", "C:\\x.mcap"] {
        assert!(matches!(check_name(bad), Err(LogsError::BadName(_))), "{bad}");
    }
    check_name("auv1_20261214T001500Z_0003.mcap").unwrap();
    let d = tempfile::tempdir().unwrap();
    assert!(matches!(resolve(d.path(), "nope.mcap"), Err(LogsError::NotFound(_))));
    assert_eq!(LogsError::NotFound("x".into()).status(), StatusCode::NOT_FOUND);
    assert_eq!(LogsError::BadName("x".into()).status(), StatusCode::BAD_REQUEST);
}

#[test]
fn the_listing_reads_robot_times_size_and_channels_from_the_summary() {
    let d = tempfile::tempdir().unwrap();
    let p = recording(d.path(), "r1.mcap");
    std::fs::write(d.path().join("notes.txt"), "not a recording").unwrap();
    std::fs::write(d.path().join("broken.mcap"), "not mcap").unwrap();
    let l = list(d.path()).unwrap();
    assert_eq!(l.len(), 1, "{l:?}");
    let i = &l[0];
    assert_eq!((i.name.as_str(), i.robot.as_deref(), i.messages, i.complete, i.synthetic), ("r1.mcap", Some("auv1"), 200, true, true));
    assert_eq!((i.start_ns, i.end_ns), (1_000_000_000, 10_900_000_000));
    assert!((i.duration_s - 9.9).abs() < 1e-9);
    assert_eq!(i.size_bytes, std::fs::metadata(&p).unwrap().len());
    assert_eq!(i.channels.len(), 2);
    assert_eq!((i.channels[0].topic.as_str(), i.channels[0].messages), ("diverwatch/auv1/health/a", 100));
    // A file cut short (a recorder still writing) is listed, as incomplete.
    let bytes = std::fs::read(&p).unwrap();
    std::fs::write(d.path().join("r2.mcap"), &bytes[..bytes.len() - 200]).unwrap();
    let l = list(d.path()).unwrap();
    assert_eq!(l.len(), 2);
    assert!(!l[1].complete);
}

#[test]
fn a_slice_holds_only_the_requested_channels_and_times() {
    let d = tempfile::tempdir().unwrap();
    let p = recording(d.path(), "r.mcap");
    let req = SliceRequest { start_s: Some(2.0), end_s: Some(3.0), channels: Some("diverwatch/auv1/health/b".into()) };
    let (bytes, rep) = slice(&p, &req).unwrap();
    assert_eq!(rep.messages, 11, "2.0 to 3.0 s inclusive at 10 Hz");
    let out = d.path().join("s.mcap");
    std::fs::write(&out, &bytes).unwrap();
    let r = RecordingReader::open(&out).unwrap();
    let ch = r.channels().unwrap();
    assert_eq!(ch.len(), 1);
    assert_eq!(ch[0].topic, "diverwatch/auv1/health/b");
    assert_eq!(ch[0].metadata.get("synthetic").map(String::as_str), Some("true"));
    for m in r.messages().unwrap() {
        let m = m.unwrap();
        assert!((2_000_000_000..=3_000_000_000).contains(&m.log_ns), "{}", m.log_ns);
    }
    assert_eq!(r.metadata(SLICE_METADATA).unwrap().unwrap()["source"], "r.mcap");
    assert!(r.metadata(RECORDING_METADATA).unwrap().is_some());

    let e = slice(&p, &SliceRequest { channels: Some("nope".into()), ..Default::default() }).unwrap_err();
    assert!(matches!(e, LogsError::BadRequest(_)) && e.to_string().contains("diverwatch/auv1/health/a"), "{e}");
    let e = slice(&p, &SliceRequest { start_s: Some(5.0), end_s: Some(1.0), ..Default::default() }).unwrap_err();
    assert!(e.to_string().contains("after"), "{e}");
    let e = slice(&p, &SliceRequest { start_s: Some(f64::NAN), ..Default::default() }).unwrap_err();
    assert!(e.to_string().contains("start_s"), "{e}");
}

#[test]
fn zenoh_queries_parse_into_list_and_slices() {
    assert_eq!(zenoh_request("list", "").unwrap(), ZenohRequest::List);
    assert_eq!(
        zenoh_request("r.mcap", "start_s=1.5;end_s=2;channels=a,b").unwrap(),
        ZenohRequest::Get { name: "r.mcap".into(), slice: SliceRequest { start_s: Some(1.5), end_s: Some(2.0), channels: Some("a,b".into()) } }
    );
    assert!(matches!(zenoh_request("../r.mcap", ""), Err(LogsError::BadName(_))));
    assert!(zenoh_request("r.mcap", "start_s=soon").unwrap_err().to_string().contains("not a number"));
    assert!(zenoh_request("r.mcap", "speed=2").unwrap_err().to_string().contains("unknown parameter"));
    let d = tempfile::tempdir().unwrap();
    let p = recording(d.path(), "r.mcap");
    let whole = answer(d.path(), &zenoh_request("r.mcap", "").unwrap()).unwrap();
    assert_eq!(whole, std::fs::read(&p).unwrap());
    let listed: Vec<RecordingInfo> = serde_json::from_slice(&answer(d.path(), &ZenohRequest::List).unwrap()).unwrap();
    assert_eq!(listed[0].name, "r.mcap");
}

#[test]
fn a_complete_file_is_outlined_from_its_end_as_a_whole_read_sees_it_and_a_torn_one_is_not() {
    let d = tempfile::tempdir().unwrap();
    let p = recording(d.path(), "r1.mcap");
    let mut o = diverwatch_recording::RecordingOutline::open(&p).unwrap().expect("a complete file has a summary");
    let whole = RecordingReader::open(&p).unwrap();
    assert_eq!(o.stats(), whole.stats().unwrap());
    assert_eq!(o.channels(), whole.channels().unwrap());
    assert_eq!(o.metadata(RECORDING_METADATA).unwrap(), whole.metadata(RECORDING_METADATA).unwrap());
    assert_eq!(o.metadata("no such record").unwrap(), None);
    // Torn (no footer): no outline, the listing reads it whole and recovers it instead.
    let bytes = std::fs::read(&p).unwrap();
    let torn = d.path().join("torn.mcap");
    std::fs::write(&torn, &bytes[..bytes.len() - 200]).unwrap();
    assert!(diverwatch_recording::RecordingOutline::open(&torn).unwrap().is_none());
    let foreign = d.path().join("foreign.mcap");
    std::fs::write(&foreign, "not mcap at all").unwrap();
    assert!(diverwatch_recording::RecordingOutline::open(&foreign).is_err());
}
