//! `diverwatch pose` end to end: the real binary, the fetched MoveNet model (scripts/setup.sh
//! runs scripts/fetch_pose_model.sh), ONNX Runtime, ffmpeg, MCAP and Zenoh on loopback.

mod support;

use diverwatch_proto::{CameraInfo, Detection2d, Detections2d, Distortion, Heartbeat, KeyExpr, Topic, TrackedPose2d};
use diverwatch_recording::RecordingReader;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::Duration;
use support::procs::{Children, client, start_router};
use support::{diverwatch_err, diverwatch_ok, path_str};

const DATA: &str = "/usr/share/doc/opencv-doc/examples/data";

fn data(name: &str) -> PathBuf {
    let p = Path::new(DATA).join(name);
    assert!(p.is_file(), "{} is missing: install the Debian package opencv-doc (scripts/setup.sh does)", p.display());
    p
}

/// A directory holding copies of the named opencv-doc files.
fn photos(dir: &Path, names: &[&str]) -> PathBuf {
    let d = dir.join("photos");
    std::fs::create_dir_all(&d).expect("cannot create the photos directory");
    for n in names {
        std::fs::copy(data(n), d.join(n)).expect("cannot copy a photo");
    }
    d
}

/// Every message of a recording by kind.
#[derive(Default)]
struct Read {
    info: Vec<CameraInfo>,
    detections: Vec<Detections2d>,
    poses: Vec<TrackedPose2d>,
}

fn read(path: &Path) -> Read {
    let r = RecordingReader::open(path).expect("cannot open the recording");
    let mut out = Read::default();
    for m in r.messages().expect("cannot read the recording") {
        let m = m.expect("an unreadable message");
        match KeyExpr::parse(&m.topic).map(|k| k.topic) {
            Some(Topic::CameraInfo { .. }) => out.info.push(r.decode(&m).expect("an undecodable CameraInfo")),
            Some(Topic::Detections { .. }) => out.detections.push(r.decode(&m).expect("undecodable Detections2d")),
            Some(Topic::Pose2d { .. }) => out.poses.push(r.decode(&m).expect("an undecodable TrackedPose2d")),
            _ => {}
        }
    }
    out
}

fn people(d: &Detections2d, min_score: f32) -> Vec<&Detection2d> {
    d.detections.iter().filter(|p| p.score >= min_score).collect()
}

#[test]
fn pose_finds_the_people_in_the_opencv_photos_and_draws_them() {
    let dir = tempfile::tempdir().unwrap();
    let src = photos(dir.path(), &["basketball1.png", "messi5.jpg"]);
    let out = dir.path().join("pose.mcap");
    let drawn = dir.path().join("drawn");
    diverwatch_ok(&["pose", "--source", path_str(&src), "--out", path_str(&out), "--birth-hits", "1", "--draw", path_str(&drawn)]);
    let r = read(&out);
    // File-name order: basketball1.png, then messi5.jpg.
    assert_eq!(r.detections.len(), 2);
    assert!(r.detections.iter().all(|d| d.layout == "coco17" && d.camera == "front"));
    let basket = people(&r.detections[0], 0.25);
    let messi = people(&r.detections[1], 0.25);
    assert_eq!((basket.len(), messi.len()), (2, 1), "{:?}", r.detections);
    // Measured once (see services/vision/tests/movenet.rs): the left player's hips' midpoint at
    // (90, 281), Messi's at (268, 236).
    let hips = |d: &Detection2d| ((d.keypoints[11].x + d.keypoints[12].x) / 2.0, (d.keypoints[11].y + d.keypoints[12].y) / 2.0);
    let h = hips(basket[0]);
    assert!((h.0 - 90.0).hypot(h.1 - 281.0) < 25.0, "{h:?}");
    let h = hips(messi[0]);
    assert!((h.0 - 268.0).hypot(h.1 - 236.0) < 25.0, "{h:?}");
    // With --birth-hits 1 every person is a track at once; the per-keypoint confidence is kept.
    assert!(r.poses.len() >= 3, "{}", r.poses.len());
    assert!(r.poses.iter().all(|p| p.keypoints.len() == 17 && p.keypoints.iter().all(|k| (0.0..=1.0).contains(&k.confidence))));
    // No calibration given: a nominal pinhole of the first frame's size, published once.
    assert_eq!(r.info.len(), 1);
    assert_eq!((r.info[0].width, r.info[0].height, r.info[0].fx, &r.info[0].distortion), (640, 480, 640.0, &Distortion::None));
    let mut files: Vec<_> = std::fs::read_dir(&drawn).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    files.sort();
    assert_eq!(files, vec!["frame_000000.png", "frame_000001.png"]);
    assert_eq!(image::image_dimensions(drawn.join("frame_000001.png")).unwrap(), (548, 342));
}

#[test]
fn an_mcap_of_foxglove_images_gives_the_same_people_as_the_files() {
    use base64::Engine;
    let dir = tempfile::tempdir().unwrap();
    let mcap_path = dir.path().join("camera.mcap");
    {
        let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&mcap_path).unwrap())).unwrap();
        let schema = w.add_schema("foxglove.CompressedImage", "jsonschema", b"{}").unwrap();
        let ch = w.add_channel(schema, "/camera/image/compressed", "json", &BTreeMap::new()).unwrap();
        for (i, name) in ["basketball1.png", "messi5.jpg"].iter().enumerate() {
            let bytes = std::fs::read(data(name)).unwrap();
            let msg = serde_json::json!({
                "timestamp": {"sec": 100 + i, "nsec": 0},
                "frame_id": "cam",
                "data": base64::engine::general_purpose::STANDARD.encode(&bytes),
                "format": if name.ends_with("png") { "png" } else { "jpeg" },
            });
            let t = (100 + i as u64) * 1_000_000_000;
            let h = mcap::records::MessageHeader { channel_id: ch, sequence: i as u32, log_time: t, publish_time: t };
            w.write_to_known_channel(&h, serde_json::to_vec(&msg).unwrap().as_slice()).unwrap();
        }
        w.finish().unwrap();
    }
    let from_mcap = dir.path().join("a.mcap");
    diverwatch_ok(&["pose", "--source", path_str(&mcap_path), "--out", path_str(&from_mcap)]);
    let src = photos(dir.path(), &["basketball1.png", "messi5.jpg"]);
    let from_files = dir.path().join("b.mcap");
    diverwatch_ok(&["pose", "--source", path_str(&src), "--out", path_str(&from_files)]);
    let (a, b) = (read(&from_mcap), read(&from_files));
    let dets = |r: &Read| r.detections.iter().map(|d| d.detections.clone()).collect::<Vec<_>>();
    assert_eq!(dets(&a), dets(&b));
    // The messages carry the images' own timestamps.
    assert_eq!(a.detections.iter().map(|d| d.header.capture_ns).collect::<Vec<_>>(), vec![100_000_000_000, 101_000_000_000]);
}

#[test]
fn a_yolo_export_with_the_papers_20_keypoints_through_the_binary() {
    let dir = tempfile::tempdir().unwrap();
    // A weightless graph with a known output (synthetic): one person at (320, 320) 100 x 200
    // input px, score 0.9, a duplicate suppressed by NMS, one under the threshold.
    let people = [[320.0, 320.0, 100.0, 200.0, 0.9], [326.0, 322.0, 100.0, 200.0, 0.85], [100.0, 500.0, 50.0, 50.0, 0.1]];
    let (dims, table) = diverwatch_vision::synthetic::yolo_table(20, &people, 8400 - people.len());
    let model = dir.path().join("diver20.onnx");
    std::fs::write(&model, diverwatch_vision::synthetic::constant_yolo_onnx(640, &dims, &table)).unwrap();
    let frames = dir.path().join("frames");
    std::fs::create_dir_all(&frames).unwrap();
    image::RgbImage::from_pixel(640, 360, image::Rgb([20, 60, 90])).save(frames.join("f.png")).unwrap();
    let out = dir.path().join("yolo.mcap");
    diverwatch_ok(&[
        "pose",
        "--detector",
        "yolo",
        "--model",
        path_str(&model),
        "--layout",
        "diver20",
        "--source",
        path_str(&frames),
        "--out",
        path_str(&out),
        "--birth-hits",
        "1",
    ]);
    let r = read(&out);
    assert_eq!(r.detections.len(), 1);
    let d = &r.detections[0];
    assert_eq!((d.layout.as_str(), d.detections.len()), ("diver20", 1), "{d:?}");
    // 640 x 360 fits 640 x 640 at scale 1 with 140 rows of padding: box 270..370 x 80..280.
    assert_eq!(d.detections[0].bbox, [270.0, 80.0, 370.0, 280.0]);
    let kp = &d.detections[0].keypoints;
    assert_eq!(kp.len(), 20);
    // Keypoint 19 (a fin tip in the paper's layout): (320 + 19, 220 + 19 x 10 - 140).
    assert_eq!((kp[19].x, kp[19].y), (339.0, 270.0));
    assert!((kp[19].confidence - 0.69).abs() < 1e-6);
    assert_eq!(r.poses.len(), 1);
    assert_eq!(r.poses[0].layout, "diver20");
    // The same export refused with another keypoint count.
    let err = diverwatch_err(&["pose", "--detector", "yolo", "--model", path_str(&model), "--source", path_str(&frames), "--out", path_str(&out)]);
    assert!(err.contains("65 rows (20 keypoints)") && err.contains("17 keypoints"), "{err}");
}

#[test]
fn bad_settings_are_clear_errors() {
    let dir = tempfile::tempdir().unwrap();
    let src = photos(dir.path(), &["messi5.jpg"]);
    let out = dir.path().join("x.mcap");
    let (s, o) = (path_str(&src), path_str(&out));
    let cases: &[(&[&str], &str)] = &[
        (&["--detector", "yolo"], "needs --model"),
        (&["--detector", "yolo", "--model", "m.onnx", "--layout", "fish12"], "give --keypoints"),
        (&["--detector", "yolo", "--model", "m.onnx", "--layout", "diver20", "--keypoints", "17"], "has 20 keypoints"),
        (&["--detector", "openpose"], "unknown detector"),
        (&["--model", "/nonexistent/movenet.onnx"], "not found"),
        (&["--layout", "diver20"], "movenet emits the 17 COCO keypoints"),
        (&["--score", "1.5"], "--score"),
        (&["--birth-hits", "0"], "birth hits"),
    ];
    for (extra, want) in cases {
        let mut args = vec!["pose", "--source", s, "--out", o];
        args.extend_from_slice(extra);
        let err = diverwatch_err(&args);
        assert!(err.contains(want), "{extra:?}: {err}");
    }
    let err = diverwatch_err(&["pose", "--source", "/nonexistent/dir", "--out", o]);
    assert!(err.contains("--source") && err.contains("no such file"), "{err}");
    let not_video = dir.path().join("notes.avi");
    std::fs::write(&not_video, "hello").unwrap();
    let err = diverwatch_err(&["pose", "--source", path_str(&not_video), "--out", o]);
    assert!(err.contains("not a video"), "{err}");
    let calib = dir.path().join("calib.yaml");
    std::fs::write(&calib, "cam0:\n  camera_model: pinhole\n  intrinsics: [500, 500, 320, 240]\n  distortion_model: radtan\n  distortion_coeffs: [0, 0, 0, 0]\n  resolution: [640, 480]\n").unwrap();
    let err = diverwatch_err(&["pose", "--source", s, "--out", o, "--calibration", path_str(&calib)]);
    assert!(err.contains("640 x 480") && err.contains("548 x 342"), "{err}");
}

#[test]
fn pose_publishes_tracks_and_camera_info_on_zenoh() {
    let dir = tempfile::tempdir().unwrap();
    // Six copies of one photo: the same two people in six frames (tracks born at the third).
    let src = dir.path().join("frames");
    std::fs::create_dir_all(&src).unwrap();
    for i in 0..6 {
        std::fs::copy(data("basketball1.png"), src.join(format!("f{i}.png"))).unwrap();
    }
    let mut children = Children::new(dir.path());
    let ep = start_router(&mut children);
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().unwrap();
    rt.block_on(async {
        let test = client(&ep, "test").await;
        let sub = test.subscribe(&KeyExpr::all()).await.unwrap();
        let calib = dir.path().join("info.yaml");
        std::fs::write(
            &calib,
            "image_width: 640\nimage_height: 480\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [500, 0, 320, 0, 500, 240, 0, 0, 1]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.1, 0.01, 0, 0, 0]\n",
        )
        .unwrap();
        children.spawn("pose", &["pose", "--mode", "client", "--connect", &ep, "--robot", "auv7", "--source", path_str(&src), "--calibration", path_str(&calib)]);
        let mut info = None;
        let mut tracks: BTreeMap<u32, usize> = BTreeMap::new();
        let mut heartbeat = false;
        let got = tokio::time::timeout(Duration::from_secs(60), async {
            while let Some(m) = sub.recv_raw().await {
                let Some(k) = KeyExpr::parse(&m.key) else { continue };
                match k.topic {
                    Topic::CameraInfo { .. } => {
                        assert_eq!(k.robot, "auv7");
                        info = Some(serde_json::from_slice::<CameraInfo>(&m.payload).unwrap());
                    }
                    Topic::Pose2d { track } => {
                        assert_eq!(k.robot, "auv7");
                        let p: TrackedPose2d = serde_json::from_slice(&m.payload).unwrap();
                        assert_eq!(p.track_id, track);
                        *tracks.entry(track).or_default() += 1;
                    }
                    Topic::Health { stage } if stage == "pose" => heartbeat |= serde_json::from_slice::<Heartbeat>(&m.payload).is_ok(),
                    _ => {}
                }
                if tracks.values().sum::<usize>() == 8 && info.is_some() && heartbeat {
                    return;
                }
            }
        })
        .await;
        assert!(got.is_ok(), "saw tracks {tracks:?}, info {}, heartbeat {heartbeat}", info.is_some());
        // Two people, each tracked from the third of six frames: 4 poses each, identities 0 and 1.
        assert_eq!(tracks, BTreeMap::from([(0, 4), (1, 4)]));
        let info = info.unwrap();
        assert_eq!((info.fx, info.distortion.clone()), (500.0, Distortion::Radtan { k1: -0.1, k2: 0.01, p1: 0.0, p2: 0.0 }));
        test.close().await;
    });
    // The source ends: pose exits by itself, successfully.
    let exited = |children: &mut Children, name: &str| loop {
        if let Some(s) = children.get(name).try_wait().unwrap() {
            break s;
        }
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(exited(&mut children, "pose").success());
    // A calibration of another camera than the frames': no later frame can be better, so the
    // service stops at the first one and says which flag is at fault.
    let hd = dir.path().join("hd.yaml");
    std::fs::write(&hd, "image_width: 1280\nimage_height: 720\ncamera_matrix:\n  rows: 3\n  cols: 3\n  data: [900, 0, 640, 0, 900, 360, 0, 0, 1]\ndistortion_model: plumb_bob\ndistortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [0, 0, 0, 0, 0]\n").unwrap();
    children.spawn("pose-hd", &["pose", "--mode", "client", "--connect", &ep, "--source", path_str(&src), "--calibration", path_str(&hd)]);
    assert!(!exited(&mut children, "pose-hd").success());
    let log = std::fs::read_to_string(dir.path().join("pose-hd.log")).unwrap();
    assert!(log.contains("--calibration") && log.contains("1280 x 720"), "{log}");
}

#[test]
fn tracks_stay_stable_on_the_pedestrian_video() {
    // vtest.avi: 768 x 576 at 10 fps, people walking across a square, about 70 px tall. MoveNet
    // at its 256 input misses most of them; at 512 it finds most. The first 15 s (150 frames).
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("vtest.mcap");
    diverwatch_ok(&["pose", "--source", path_str(&data("vtest.avi")), "--input-size", "512", "--max-frames", "150", "--out", path_str(&out)]);
    let r = read(&out);
    assert_eq!(r.detections.len(), 150);
    let mut tracks: BTreeMap<u32, Vec<&TrackedPose2d>> = BTreeMap::new();
    for p in &r.poses {
        tracks.entry(p.track_id).or_default().push(p);
    }
    let frame = |p: &TrackedPose2d| (p.header.capture_ns as f64 / 1e8).round() as i64;
    let long: Vec<u32> = tracks.iter().filter(|(_, v)| v.len() >= 60).map(|(&k, _)| k).collect();
    // Several people are followed for most of the 15 s, each under one identity...
    assert!(long.len() >= 4, "long tracks {long:?} of {:?}", tracks.iter().map(|(k, v)| (k, v.len())).collect::<Vec<_>>());
    // ...with few identities overall (no churn of new ids for the same people).
    assert!(tracks.len() <= 14, "{} identities", tracks.len());
    for (&id, v) in &tracks {
        for w in v.windows(2) {
            let (a, b) = (w[0], w[1]);
            let gap = (frame(b) - frame(a)) as f32;
            assert!(gap >= 1.0, "track {id} twice in one frame");
            // A walker moves about 5 px per frame here; an identity switch to another person
            // would jump by a body width or more. Half a body height per frame is the bound.
            let (ca, cb) = (((a.bbox[0] + a.bbox[2]) / 2.0, (a.bbox[1] + a.bbox[3]) / 2.0), ((b.bbox[0] + b.bbox[2]) / 2.0, (b.bbox[1] + b.bbox[3]) / 2.0));
            let step = (ca.0 - cb.0).hypot(ca.1 - cb.1) / gap;
            let height = (a.bbox[3] - a.bbox[1]).max(20.0);
            assert!(step < 0.5 * height, "track {id} jumps {step:.1} px per frame at {} (box height {height:.0})", frame(b));
        }
    }
}

#[test]
fn the_pedestrian_video_runs_through_the_whole_chain() {
    // vtest.avi's first 30 s through pose -> track -> lift -> features -> classify -> monitor in
    // one process (`analyse`, the stage objects the services run), recorded, then replayed.
    let dir = tempfile::tempdir().unwrap();
    let (json, out) = (dir.path().join("report.json"), dir.path().join("run.mcap"));
    let video = data("vtest.avi");
    let stdout = diverwatch_ok(&[
        "analyse",
        "--source",
        path_str(&video),
        "--input-size",
        "512",
        "--max-frames",
        "300",
        "--json",
        path_str(&json),
        "--out",
        path_str(&out),
    ]);
    eprintln!("{stdout}");
    let r: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let n = |v: &serde_json::Value| v.as_u64().unwrap();
    assert_eq!(n(&r["frames"]), 300);
    assert_eq!(n(&r["refused"]), 0);
    // Measured: 1173 of 1439 tracked poses lifted (the rest are the first 26 frames of each
    // track); with the training time base (0.3 confidence, 0.3 s gaps) it was 178.
    let (tracked, lifted) = (n(&r["tracked_poses"]), n(&r["lifted_poses"]));
    assert!(lifted * 10 >= tracked * 7, "{lifted} of {tracked} tracked poses lifted");
    assert!(n(&r["windows"]) > 300 && n(&r["predictions"]) == n(&r["windows"]), "{r}");
    let tracks = r["tracks"].as_array().unwrap();
    let long: Vec<&serde_json::Value> = tracks.iter().filter(|t| n(&t["lifted"]) >= 80).collect();
    assert!(long.len() >= 5, "{} tracks with 80 lifted poses", long.len());
    for t in tracks {
        // The centred lifter's poses are 1.3 s behind the frames; the monitor must not take
        // that for the person leaving view.
        assert_eq!(n(&t["lost_in_view"]), 0, "track {} turned LOST while in view", t["track"]);
    }
    for t in &long {
        // Everyone followed long enough gets predictions and a decided state.
        let secs = t["seconds"].as_object().unwrap();
        let decided = secs.get("SWIMMING").and_then(|v| v.as_f64()).unwrap_or(0.0) + secs.get("NOT_SWIMMING").and_then(|v| v.as_f64()).unwrap_or(0.0);
        assert!(n(&t["predictions"]) > 0 && decided > 0.0, "track {t}");
    }
    // The walking people are reported as moving. Measured with the shipped lifters (trained with
    // the acceleration loss): 6 crossing tracks, 370 of 408 predictions moving (91 %), SWIMMING
    // 95 % of their decided time; the MPJPE-only lifter before them gave about half.
    let crossing = &r["by_image_speed"][0];
    assert_eq!(crossing["group"], "crossing");
    let (preds, moving) = (n(&crossing["predictions"]), n(&crossing["moving_predictions"]));
    assert!(n(&crossing["tracks"]) >= 5 && preds > 300, "{crossing}");
    assert!(moving * 10 >= preds * 8, "walkers called moving in {moving} of {preds} predictions");
    let (swimming, not_swimming) = (crossing["seconds_swimming"].as_f64().unwrap(), crossing["seconds_not_swimming"].as_f64().unwrap());
    assert!(swimming >= 0.85 * (swimming + not_swimming), "walkers SWIMMING {swimming} s, NOT_SWIMMING {not_swimming} s");
    // Every stage is timed, and the pose network is the cost that dominates.
    let stages = r["stages"].as_array().unwrap();
    let median = |name: &str| stages.iter().find(|s| s["stage"].as_str().unwrap().starts_with(name)).unwrap()["median_ms"].as_f64().unwrap();
    assert_eq!(stages.len(), 10);
    assert!(stages.iter().all(|s| s["median_ms"].as_f64().is_some_and(|m| m >= 0.0)));
    assert!(median("pose inference") > median("letterbox") && median("total") >= median("pose inference"));
    // The recording replays to the same predictions.
    let replayed = dir.path().join("replayed.mcap");
    diverwatch_ok(&["replay", path_str(&out), "--out", path_str(&replayed)]);
    let rr = RecordingReader::open(&replayed).unwrap();
    let predictions = rr.messages().unwrap().filter(|m| m.as_ref().unwrap().topic.ends_with("/prediction")).count() as u64;
    assert_eq!(predictions, n(&r["predictions"]));
}
