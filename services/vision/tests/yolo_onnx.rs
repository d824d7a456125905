//! The YOLO-pose decoding path through ONNX Runtime, on graphs built here whose output is a
//! known constant tensor (no weights: synthetic by construction), for K = 17 and K = 20.

use diverwatch_vision::decode::YoloConfig;
use diverwatch_vision::synthetic::{constant_yolo_onnx, yolo_table};
use diverwatch_vision::{DetectorConfig, PoseDetector};
use image::RgbImage;

/// People in input pixels (cx, cy, w, h, score). The second overlaps the first (IoU 0.82) and
/// must be suppressed; the fourth is under the score threshold.
const PEOPLE: [[f32; 5]; 4] =
    [[320.0, 320.0, 100.0, 200.0, 0.9], [330.0, 320.0, 100.0, 200.0, 0.8], [500.0, 300.0, 60.0, 120.0, 0.7], [100.0, 500.0, 50.0, 50.0, 0.1]];

/// 640 x 640 input has 80² + 40² + 20² = 8400 anchors, as a real export.
const ANCHORS: usize = 8400;

fn model(dir: &std::path::Path, k: usize, transposed: bool) -> std::path::PathBuf {
    let (mut dims, mut table) = yolo_table(k, &PEOPLE, ANCHORS - PEOPLE.len());
    if transposed {
        let (c, a) = (dims[1], dims[2]);
        let mut t = vec![0f32; c * a];
        for ci in 0..c {
            for ai in 0..a {
                t[ai * c + ci] = table[ci * a + ai];
            }
        }
        table = t;
        dims = vec![1, a, c];
    }
    let p = dir.join(format!("yolo-k{k}-{transposed}.onnx"));
    std::fs::write(&p, constant_yolo_onnx(640, &dims, &table)).expect("cannot write the ONNX graph");
    p
}

fn cfg(k: usize, layout: &str) -> DetectorConfig {
    DetectorConfig::yolo(YoloConfig { keypoints: k, layout: layout.into(), ..YoloConfig::default() })
}

#[test]
fn constant_outputs_decode_to_hand_computed_people_for_k17_and_k20() {
    let dir = tempfile::tempdir().unwrap();
    // A 1280 x 720 frame: scale 0.5 into 640 x 640, 140 rows of padding on top.
    let frame = RgbImage::from_pixel(1280, 720, image::Rgb([40, 80, 120]));
    for (k, layout) in [(17, "coco17"), (20, "diver20")] {
        for transposed in [false, true] {
            let mut d = PoseDetector::load(&model(dir.path(), k, transposed), cfg(k, layout)).unwrap();
            assert_eq!(d.layout(), layout);
            let (dets, _) = d.detect(&frame).unwrap();
            assert_eq!(dets.len(), 2, "k {k} transposed {transposed}: {dets:?}");
            // Person 1: box 270..370 x 220..420 input px -> frame (x / 0.5, (y - 140) / 0.5).
            assert_eq!(dets[0].score, 0.9);
            assert_eq!(dets[0].bbox, [540.0, 160.0, 740.0, 560.0]);
            // Person 3: 470..530 x 240..360 -> 940..1060 x 200..440.
            assert_eq!(dets[1].score, 0.7);
            assert_eq!(dets[1].bbox, [940.0, 200.0, 1060.0, 440.0]);
            assert_eq!(dets[0].keypoints.len(), k);
            for (j, p) in dets[0].keypoints.iter().enumerate() {
                let j = j as f32;
                let want = ((320.0 + j) * 2.0, (220.0 + j * 200.0 / k as f32 - 140.0) * 2.0);
                assert!((p.x - want.0).abs() < 1e-3 && (p.y - want.1).abs() < 1e-3, "k {k} joint {j}: {p:?} vs {want:?}");
                assert!((p.confidence - (0.5 + j / 100.0)).abs() < 1e-6);
            }
        }
    }
}

#[test]
fn frames_of_any_size_go_through_the_fixed_input() {
    let dir = tempfile::tempdir().unwrap();
    let mut d = PoseDetector::load(&model(dir.path(), 17, false), cfg(17, "coco17")).unwrap();
    for (w, h) in [(640, 640), (320, 640), (1, 1), (1920, 1080)] {
        let lb = d.letterbox_for(w, h);
        assert_eq!((lb.width, lb.height), (640, 640));
        let (dets, _) = d.detect(&RgbImage::new(w, h)).unwrap();
        assert_eq!(dets.len(), 2, "{w} x {h}");
        // Boxes stay inside the frame.
        for x in &dets {
            assert!(x.bbox[0] >= 0.0 && x.bbox[2] <= w as f32 && x.bbox[1] >= 0.0 && x.bbox[3] <= h as f32, "{w} x {h}: {:?}", x.bbox);
        }
    }
}

#[test]
fn a_model_with_another_keypoint_count_is_refused_at_load() {
    let dir = tempfile::tempdir().unwrap();
    let err = PoseDetector::load(&model(dir.path(), 17, false), cfg(20, "diver20")).unwrap_err().to_string();
    assert!(err.contains("56 rows (17 keypoints)") && err.contains("20 keypoints"), "{err}");
    // A MoveNet contract on a YOLO graph: the input type is wrong.
    let err = PoseDetector::load(&model(dir.path(), 17, false), DetectorConfig::movenet()).unwrap_err().to_string();
    assert!(err.contains("expected int32 [1, H, W, 3] (MoveNet)"), "{err}");
    let err = PoseDetector::load(&dir.path().join("missing.onnx"), cfg(17, "coco17")).unwrap_err().to_string();
    assert!(err.contains("not found"), "{err}");
    let junk = dir.path().join("junk.onnx");
    std::fs::write(&junk, b"not onnx").unwrap();
    assert!(PoseDetector::load(&junk, cfg(17, "coco17")).unwrap_err().to_string().contains("ONNX Runtime"));
}
