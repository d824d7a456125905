#![allow(clippy::unwrap_used)] // tests
use super::*;
use diverwatch_proto::{KeyExpr, RECORDING_METADATA, Topic};
use diverwatch_recording::{RecordingReader, RecordingWriter};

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
    let out = d.path().join("s.mcap");
    let (rep, _) = slice(&p, &req, std::fs::File::create(&out).unwrap()).unwrap();
    assert_eq!(rep.messages, 11, "2.0 to 3.0 s inclusive at 10 Hz");
    assert_eq!(rep.bytes, std::fs::metadata(&out).unwrap().len());
    assert_eq!(rep.channels, vec!["diverwatch/auv1/health/b".to_string()]);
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

    let scratch = || std::io::Cursor::new(Vec::new());
    let e = slice(&p, &SliceRequest { channels: Some("nope".into()), ..Default::default() }, scratch()).unwrap_err();
    assert!(matches!(e, LogsError::BadRequest(_)) && e.to_string().contains("diverwatch/auv1/health/a"), "{e}");
    let e = slice(&p, &SliceRequest { start_s: Some(5.0), end_s: Some(1.0), ..Default::default() }, scratch()).unwrap_err();
    assert!(e.to_string().contains("after"), "{e}");
    let e = slice(&p, &SliceRequest { start_s: Some(f64::NAN), ..Default::default() }, scratch()).unwrap_err();
    assert!(e.to_string().contains("start_s"), "{e}");
}

#[test]
fn a_torn_file_is_sliced_to_its_last_record_and_a_damaged_complete_one_is_refused() {
    let d = tempfile::tempdir().unwrap();
    let p = recording(d.path(), "r.mcap");
    let bytes = std::fs::read(&p).unwrap();
    // Torn: the footer gone, as a crash leaves a file; then cut in the middle of its data.
    let torn = d.path().join("torn.mcap");
    let all = SliceRequest { start_s: Some(0.0), ..Default::default() };
    std::fs::write(&torn, &bytes[..bytes.len() - 200]).unwrap();
    let (rep, out) = slice(&torn, &all, std::io::Cursor::new(Vec::new())).unwrap();
    assert_eq!(rep.messages, 200, "every message of the torn file");
    let back = d.path().join("back.mcap");
    std::fs::write(&back, out.into_inner()).unwrap();
    assert_eq!(RecordingReader::open(&back).unwrap().stats().unwrap().messages, 200);
    std::fs::write(&torn, &bytes[..64]).unwrap();
    let (rep, _) = slice(&torn, &all, std::io::Cursor::new(Vec::new())).unwrap();
    // Cut inside the header: a valid, empty slice.
    assert_eq!(rep.messages, 0);
    // Complete but damaged inside: bytes of the one chunk flipped (its CRC no longer matches).
    let mut flipped = bytes.clone();
    for b in &mut flipped[300..364] {
        *b ^= 0xA5;
    }
    let bad = d.path().join("bad.mcap");
    std::fs::write(&bad, &flipped).unwrap();
    let e = slice(&bad, &all, std::io::Cursor::new(Vec::new())).map(|(rep, _)| rep).unwrap_err();
    assert!(e.to_string().contains("damaged MCAP file") && e.status() == axum::http::StatusCode::UNPROCESSABLE_ENTITY, "{e}");
    // Not MCAP at all.
    std::fs::write(d.path().join("foreign.mcap"), "hello").unwrap();
    let e = slice(&d.path().join("foreign.mcap"), &all, std::io::Cursor::new(Vec::new())).unwrap_err();
    assert!(e.to_string().contains("not an MCAP file"), "{e}");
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
    // Every answer goes out in chunks and comes back whole.
    let over_zenoh = |req: &ZenohRequest| -> Vec<u8> {
        let (src, len) = answer(d.path(), req).unwrap().into_reader();
        let mut back = Reassembly::new(Vec::new());
        for reply in chunks(src, len, 1000) {
            back.accept(&reply.unwrap()).unwrap();
        }
        back.finish().unwrap()
    };
    assert_eq!(over_zenoh(&zenoh_request("r.mcap", "").unwrap()), std::fs::read(&p).unwrap());
    let listed: Vec<RecordingInfo> = serde_json::from_slice(&over_zenoh(&ZenohRequest::List)).unwrap();
    assert_eq!(listed[0].name, "r.mcap");
    let cut = over_zenoh(&zenoh_request("r.mcap", "start_s=2;end_s=3").unwrap());
    let cut_path = d.path().join("cut.mcap.part");
    std::fs::write(&cut_path, cut).unwrap();
    assert_eq!(RecordingReader::open(&cut_path).unwrap().stats().unwrap().messages, 22);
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
