//! The fetched MoveNet multipose model (scripts/fetch_pose_model.sh) through our decoder, on real
//! photographs from Debian's opencv-doc package. Positions were measured once with this model
//! at input 256 and checked on the drawn figure (docs/pose-opencv.png): each lies on the person.

use diverwatch_proto::Detection2d;
use diverwatch_vision::{DetectorConfig, PoseDetector, default_movenet_path};

const DATA: &str = "/usr/share/doc/opencv-doc/examples/data";

fn detector() -> PoseDetector {
    let p = default_movenet_path();
    assert!(p.is_file(), "{} is missing: run scripts/fetch_pose_model.sh (scripts/setup.sh does)", p.display());
    PoseDetector::load(&p, DetectorConfig::movenet()).expect("cannot load MoveNet")
}

fn photo(name: &str) -> image::RgbImage {
    let p = format!("{DATA}/{name}");
    image::open(&p).unwrap_or_else(|e| panic!("{p}: {e} (install the Debian package opencv-doc: scripts/setup.sh)")).to_rgb8()
}

fn mid(d: &Detection2d, a: usize, b: usize) -> (f32, f32) {
    ((d.keypoints[a].x + d.keypoints[b].x) / 2.0, (d.keypoints[a].y + d.keypoints[b].y) / 2.0)
}

fn near(p: (f32, f32), want: (f32, f32), tol: f32) -> bool {
    (p.0 - want.0).hypot(p.1 - want.1) <= tol
}

/// The anatomy every upright person shows: head keypoints above the shoulders, shoulders above
/// the hips, hips above the ankles (image y grows downwards), every confident joint inside the
/// person's box (with a margin of a tenth of its size).
fn upright_anatomy(d: &Detection2d, min_conf: f32) {
    let kp = &d.keypoints;
    assert_eq!(kp.len(), 17);
    let conf = |i: usize| kp[i].confidence >= min_conf;
    let y = |i: usize| kp[i].y;
    for head in (0..5).filter(|&i| conf(i)) {
        for s in [5, 6].into_iter().filter(|&i| conf(i)) {
            assert!(y(head) < y(s), "head point {head} ({}) not above shoulder {s} ({})", y(head), y(s));
        }
    }
    for s in [5, 6].into_iter().filter(|&i| conf(i)) {
        for h in [11, 12].into_iter().filter(|&i| conf(i)) {
            assert!(y(s) < y(h), "shoulder {s} not above hip {h}");
        }
    }
    for h in [11, 12].into_iter().filter(|&i| conf(i)) {
        for a in [15, 16].into_iter().filter(|&i| conf(i)) {
            assert!(y(h) < y(a), "hip {h} not above ankle {a}");
        }
    }
    let [x0, y0, x1, y1] = d.bbox;
    let (mx, my) = ((x1 - x0) * 0.1, (y1 - y0) * 0.1);
    for (i, k) in kp.iter().enumerate().filter(|(i, _)| conf(*i)) {
        assert!(k.x >= x0 - mx && k.x <= x1 + mx && k.y >= y0 - my && k.y <= y1 + my, "joint {i} {k:?} outside box {:?}", d.bbox);
    }
}

#[test]
fn finds_both_basketball_players_with_their_joints_in_place() {
    let mut det = detector();
    let img = photo("basketball1.png");
    let (d, _) = det.detect(&img).unwrap();
    let people: Vec<&Detection2d> = d.iter().filter(|p| p.score >= 0.25).collect();
    assert_eq!(people.len(), 2, "{d:?}");
    // The player on the left is the clearer one (measured score 0.66; the one on the right,
    // partly cut off by the frame edge, 0.32).
    let (left, right) = (people[0], people[1]);
    assert!(left.score > 0.5, "{}", left.score);
    assert!((left.bbox[0] + left.bbox[2]) / 2.0 < 200.0 && (right.bbox[0] + right.bbox[2]) / 2.0 > 450.0, "{:?} {:?}", left.bbox, right.bbox);
    // Both stand full height in the frame: boxes from near the top to the bottom edge.
    for p in [left, right] {
        assert!(p.bbox[3] - p.bbox[1] > 350.0, "{:?}", p.bbox);
    }
    upright_anatomy(left, 0.3);
    upright_anatomy(right, 0.3);
    // Measured once (px): nose (94, 112), hips' midpoint (90, 281), ankles' midpoint (88, 455).
    assert!(near((left.keypoints[0].x, left.keypoints[0].y), (94.0, 112.0), 20.0), "{:?}", left.keypoints[0]);
    assert!(near(mid(left, 11, 12), (90.0, 281.0), 25.0), "{:?}", mid(left, 11, 12));
    assert!(near(mid(left, 15, 16), (88.0, 455.0), 30.0), "{:?}", mid(left, 15, 16));
    // The right player's eyes, measured once: their midpoint near (516, 78).
    assert!(near(mid(right, 1, 2), (516.0, 78.0), 25.0), "{:?}", mid(right, 1, 2));
}

#[test]
fn finds_messi_with_his_joints_in_place() {
    let mut det = detector();
    let img = photo("messi5.jpg");
    let (d, _) = det.detect(&img).unwrap();
    let people: Vec<&Detection2d> = d.iter().filter(|p| p.score >= 0.25).collect();
    assert_eq!(people.len(), 1, "{d:?}");
    let m = people[0];
    assert!(m.score > 0.5, "{}", m.score);
    upright_anatomy(m, 0.5);
    // Measured once (px, 548 x 342 photo): nose (246, 115), shoulders' midpoint (238, 126),
    // hips' midpoint (268, 236); his arms are spread: wrists far apart on either side.
    assert!(near((m.keypoints[0].x, m.keypoints[0].y), (246.0, 115.0), 20.0), "{:?}", m.keypoints[0]);
    assert!(near(mid(m, 5, 6), (238.0, 126.0), 20.0), "{:?}", mid(m, 5, 6));
    assert!(near(mid(m, 11, 12), (268.0, 236.0), 25.0), "{:?}", mid(m, 11, 12));
    assert!((m.keypoints[9].x - m.keypoints[10].x).abs() > 150.0, "wrists {:?} {:?}", m.keypoints[9], m.keypoints[10]);
}

#[test]
fn any_frame_size_and_a_blank_frame() {
    let mut det = detector();
    // A blank frame has nobody in it; odd sizes go through the letterbox.
    for (w, h) in [(640, 480), (101, 333), (1000, 50)] {
        let (d, _) = det.detect(&image::RgbImage::from_pixel(w, h, image::Rgb([128, 128, 128]))).unwrap();
        assert!(d.iter().all(|p| p.score < 0.25), "{w} x {h}: {d:?}");
    }
    // The same photo scaled down by two gives the same people at half the coordinates.
    let img = photo("basketball1.png");
    let half = image::imageops::resize(&img, 320, 240, image::imageops::FilterType::Triangle);
    let (full, _) = det.detect(&img).unwrap();
    let (small, _) = det.detect(&half).unwrap();
    let a = full.iter().find(|p| p.score > 0.5).unwrap();
    let b = small.iter().find(|p| p.score > 0.4).unwrap();
    assert!(near(mid(a, 11, 12), (mid(b, 11, 12).0 * 2.0, mid(b, 11, 12).1 * 2.0), 20.0));
}
