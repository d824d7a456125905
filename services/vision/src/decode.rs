//! Decoders of pose network outputs into [`Detection2d`]s in frame pixels. Pure functions of the
//! output tensor, its shape and the [`Letterbox`] the frame went through.
//!
//! - YOLOv8 / YOLO11-pose exports: one output `[1, 5 + 3K, anchors]` (rows: box centre x, y,
//!   width, height in input pixels, person score, then K times keypoint x, y, confidence; scores
//!   and keypoint confidences already through the sigmoid). The transposed `[1, anchors, 5 + 3K]`
//!   that some exporters write is read too. Score threshold, then greedy non-maximum suppression.
//! - MoveNet multipose: `[1, 6, 56]`, six people, each 17 times (y, x, score) normalised to the
//!   input size, then the box (y_min, x_min, y_max, x_max) and the person score.

use crate::letterbox::Letterbox;
use diverwatch_proto::{Detection2d, Keypoint2d};

/// Why an output tensor could not be decoded.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DecodeError {
    #[error("{decoder}: output of shape {shape:?} is not {expected}")]
    Shape { decoder: &'static str, shape: Vec<usize>, expected: String },
    #[error("{decoder}: output holds {got} values, its shape {shape:?} says {want}")]
    Length { decoder: &'static str, shape: Vec<usize>, got: usize, want: usize },
}

/// Settings of the YOLO-pose decoder.
#[derive(Debug, Clone, PartialEq)]
pub struct YoloConfig {
    /// Keypoints per person (K): 17 for COCO, 20 for the paper's diver layout, any for a custom one.
    pub keypoints: usize,
    /// Keypoint layout name written into the messages (`coco17`, `diver20`, or a custom name).
    pub layout: String,
    /// Person score below which an anchor is ignored.
    pub score_threshold: f32,
    /// Overlap (IoU) above which the lower-scoring of two boxes is suppressed.
    pub iou_threshold: f32,
    /// At most this many people per frame (highest scores first).
    pub max_detections: usize,
}

impl Default for YoloConfig {
    fn default() -> Self {
        YoloConfig { keypoints: 17, layout: "coco17".into(), score_threshold: 0.25, iou_threshold: 0.45, max_detections: 20 }
    }
}

/// Settings of the MoveNet multipose decoder.
#[derive(Debug, Clone, PartialEq)]
pub struct MoveNetConfig {
    /// Person score below which a person slot is ignored.
    pub score_threshold: f32,
}

impl Default for MoveNetConfig {
    fn default() -> Self {
        MoveNetConfig { score_threshold: 0.2 }
    }
}

/// MoveNet multipose: people per output and values per person.
pub const MOVENET_PEOPLE: usize = 6;
/// 17 keypoints x (y, x, score) + box (4) + score.
pub const MOVENET_VALUES: usize = 56;
/// MoveNet's keypoints: COCO-17.
pub const MOVENET_KEYPOINTS: usize = 17;

/// Intersection over union of two `[x_min, y_min, x_max, y_max]` boxes (0 for empty boxes).
pub fn iou(a: &[f32; 4], b: &[f32; 4]) -> f32 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let area = |r: &[f32; 4]| (r[2] - r[0]).max(0.0) * (r[3] - r[1]).max(0.0);
    let union = area(a) + area(b) - inter;
    if union > 0.0 { inter / union } else { 0.0 }
}

/// Greedy non-maximum suppression: indices of the boxes kept, highest score first; a box is
/// dropped when it overlaps a kept one by more than `iou_threshold`. At most `max_keep`.
pub fn nms(boxes: &[[f32; 4]], scores: &[f32], iou_threshold: f32, max_keep: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..boxes.len().min(scores.len())).collect();
    order.sort_by(|&a, &b| scores[b].total_cmp(&scores[a]));
    let mut keep: Vec<usize> = Vec::new();
    for i in order {
        if keep.len() >= max_keep {
            break;
        }
        if keep.iter().all(|&k| iou(&boxes[k], &boxes[i]) <= iou_threshold) {
            keep.push(i);
        }
    }
    keep
}

fn clamp_box(b: [f32; 4], w: u32, h: u32) -> [f32; 4] {
    let (w, h) = (w as f32, h as f32);
    [b[0].clamp(0.0, w), b[1].clamp(0.0, h), b[2].clamp(0.0, w), b[3].clamp(0.0, h)]
}

/// Decodes a YOLO-pose output of `shape` (`[1, 5 + 3K, A]` or `[1, A, 5 + 3K]`) for a frame of
/// `frame_w x frame_h` that went through `lb`. Detections sorted by score, highest first.
pub fn decode_yolo(output: &[f32], shape: &[usize], cfg: &YoloConfig, lb: &Letterbox, frame_w: u32, frame_h: u32) -> Result<Vec<Detection2d>, DecodeError> {
    const NAME: &str = "YOLO-pose decoder";
    let values = 5 + 3 * cfg.keypoints;
    let shape_err = || DecodeError::Shape {
        decoder: NAME,
        shape: shape.to_vec(),
        expected: format!("[1, {values}, anchors] or [1, anchors, {values}] (5 + 3 x {} keypoints)", cfg.keypoints),
    };
    let (anchors, channel_major) = match *shape {
        [1, c, a] if c == values => (a, true),
        [1, a, c] if c == values => (a, false),
        _ => return Err(shape_err()),
    };
    if output.len() != values * anchors {
        return Err(DecodeError::Length { decoder: NAME, shape: shape.to_vec(), got: output.len(), want: values * anchors });
    }
    let at = |v: usize, a: usize| if channel_major { output[v * anchors + a] } else { output[a * values + v] };
    let mut candidates = Vec::new();
    let mut boxes = Vec::new();
    let mut scores = Vec::new();
    for a in 0..anchors {
        let s = at(4, a);
        // Below the threshold, or not comparable with it (a NaN score or threshold).
        if matches!(s.partial_cmp(&cfg.score_threshold), None | Some(std::cmp::Ordering::Less)) {
            continue;
        }
        let (cx, cy, w, h) = (at(0, a), at(1, a), at(2, a), at(3, a));
        candidates.push(a);
        boxes.push([cx - w / 2.0, cy - h / 2.0, cx + w / 2.0, cy + h / 2.0]);
        scores.push(s);
    }
    let keep = nms(&boxes, &scores, cfg.iou_threshold, cfg.max_detections);
    Ok(keep
        .into_iter()
        .map(|i| {
            let a = candidates[i];
            let b = boxes[i];
            let p0 = lb.to_frame(b[0], b[1]);
            let p1 = lb.to_frame(b[2], b[3]);
            let keypoints = (0..cfg.keypoints)
                .map(|k| {
                    let [x, y] = lb.to_frame(at(5 + 3 * k, a), at(6 + 3 * k, a));
                    Keypoint2d { x, y, confidence: at(7 + 3 * k, a) }
                })
                .collect();
            Detection2d { bbox: clamp_box([p0[0], p0[1], p1[0], p1[1]], frame_w, frame_h), score: scores[i], keypoints }
        })
        .collect())
}

/// Decodes a MoveNet multipose output (`[1, 6, 56]`) for a frame of `frame_w x frame_h` that
/// went through `lb`. Detections sorted by score, highest first.
pub fn decode_movenet(
    output: &[f32],
    shape: &[usize],
    cfg: &MoveNetConfig,
    lb: &Letterbox,
    frame_w: u32,
    frame_h: u32,
) -> Result<Vec<Detection2d>, DecodeError> {
    const NAME: &str = "MoveNet decoder";
    let people = match *shape {
        [1, p, MOVENET_VALUES] => p,
        _ => {
            return Err(DecodeError::Shape { decoder: NAME, shape: shape.to_vec(), expected: format!("[1, people, {MOVENET_VALUES}]") });
        }
    };
    if output.len() != people * MOVENET_VALUES {
        return Err(DecodeError::Length { decoder: NAME, shape: shape.to_vec(), got: output.len(), want: people * MOVENET_VALUES });
    }
    let (iw, ih) = (lb.width as f32, lb.height as f32);
    let mut out: Vec<Detection2d> = output
        .chunks_exact(MOVENET_VALUES)
        .filter(|p| p[55] >= cfg.score_threshold)
        .map(|p| {
            let keypoints = (0..MOVENET_KEYPOINTS)
                .map(|k| {
                    let [x, y] = lb.to_frame(p[3 * k + 1] * iw, p[3 * k] * ih);
                    Keypoint2d { x, y, confidence: p[3 * k + 2] }
                })
                .collect();
            let p0 = lb.to_frame(p[52] * iw, p[51] * ih);
            let p1 = lb.to_frame(p[54] * iw, p[53] * ih);
            Detection2d { bbox: clamp_box([p0[0], p0[1], p1[0], p1[1]], frame_w, frame_h), score: p[55], keypoints }
        })
        .collect();
    out.sort_by(|a, b| b.score.total_cmp(&a.score));
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iou_hand_values() {
        let a = [0.0, 0.0, 10.0, 10.0];
        assert_eq!(iou(&a, &a), 1.0);
        // Overlap 5 x 10 = 50, union 100 + 100 - 50 = 150.
        assert!((iou(&a, &[5.0, 0.0, 15.0, 10.0]) - 1.0 / 3.0).abs() < 1e-6);
        assert_eq!(iou(&a, &[20.0, 20.0, 30.0, 30.0]), 0.0);
        assert_eq!(iou(&[0.0, 0.0, 0.0, 0.0], &[0.0, 0.0, 0.0, 0.0]), 0.0);
    }

    #[test]
    fn nms_keeps_the_best_of_each_cluster() {
        let boxes = [[0.0, 0.0, 10.0, 10.0], [1.0, 0.0, 11.0, 10.0], [50.0, 50.0, 60.0, 60.0], [5.0, 0.0, 15.0, 10.0]];
        let scores = [0.8, 0.9, 0.5, 0.7];
        // 1 (0.9) suppresses 0 (IoU 0.82) and 3 (IoU 0.43 > 0.4), 2 stands alone.
        assert_eq!(nms(&boxes, &scores, 0.4, 10), vec![1, 2]);
        // At 0.45 the box 3 survives.
        assert_eq!(nms(&boxes, &scores, 0.45, 10), vec![1, 3, 2]);
        assert_eq!(nms(&boxes, &scores, 0.45, 1), vec![1]);
    }

    /// A channel-major YOLO output with one person per entry of `people`: (cx, cy, w, h, score)
    /// and keypoints at (cx + k, cy - k) with confidence 0.5 + k / 100.
    fn yolo_output(k: usize, people: &[[f32; 5]], channel_major: bool) -> (Vec<f32>, Vec<usize>) {
        let values = 5 + 3 * k;
        let a = people.len();
        let mut out = vec![0f32; values * a];
        for (i, p) in people.iter().enumerate() {
            let mut v: Vec<f32> = p.to_vec();
            for j in 0..k {
                v.extend([p[0] + j as f32, p[1] - j as f32, 0.5 + j as f32 / 100.0]);
            }
            for (c, x) in v.into_iter().enumerate() {
                if channel_major {
                    out[c * a + i] = x;
                } else {
                    out[i * values + c] = x;
                }
            }
        }
        let shape = if channel_major { vec![1, values, a] } else { vec![1, a, values] };
        (out, shape)
    }

    #[test]
    fn yolo_maps_back_to_frame_pixels_in_both_layouts() {
        let people = [[320.0, 320.0, 100.0, 200.0, 0.9], [330.0, 320.0, 100.0, 200.0, 0.6], [100.0, 200.0, 40.0, 80.0, 0.1]];
        let lb = Letterbox::fit(1280, 720, 640, 640);
        for k in [17, 20] {
            for channel_major in [true, false] {
                let (out, shape) = yolo_output(k, &people, channel_major);
                let cfg = YoloConfig { keypoints: k, ..YoloConfig::default() };
                let d = decode_yolo(&out, &shape, &cfg, &lb, 1280, 720).unwrap();
                // The second box overlaps the first by IoU 0.82: suppressed; the third is under
                // the threshold.
                assert_eq!(d.len(), 1, "{d:?}");
                // Box 270..370 x 220..420 in the input; frame = (input - (0, 140)) / 0.5.
                assert_eq!(d[0].bbox, [540.0, 160.0, 740.0, 560.0]);
                assert_eq!(d[0].keypoints.len(), k);
                let last = d[0].keypoints[k - 1];
                let j = (k - 1) as f32;
                assert_eq!((last.x, last.y), ((320.0 + j) * 2.0, (320.0 - j - 140.0) * 2.0));
                assert!((last.confidence - (0.5 + j / 100.0)).abs() < 1e-6);
            }
        }
    }

    #[test]
    fn yolo_refuses_a_wrong_keypoint_count() {
        let (out, shape) = yolo_output(17, &[[1.0, 1.0, 1.0, 1.0, 0.9]], true);
        let cfg = YoloConfig { keypoints: 20, ..YoloConfig::default() };
        let err = decode_yolo(&out, &shape, &cfg, &Letterbox::fit(640, 640, 640, 640), 640, 640).unwrap_err();
        assert!(err.to_string().contains("5 + 3 x 20 keypoints"), "{err}");
        let err = decode_yolo(&out[1..], &shape, &YoloConfig::default(), &Letterbox::fit(640, 640, 640, 640), 640, 640).unwrap_err();
        assert!(matches!(err, DecodeError::Length { .. }), "{err}");
    }

    #[test]
    fn movenet_maps_normalised_coordinates_to_frame_pixels() {
        // 640 x 480 frame in a 256 x 192 input: scale 0.4, no padding.
        let lb = Letterbox::fit_longer_side(640, 480, 256, 32);
        let mut out = vec![0f32; MOVENET_PEOPLE * MOVENET_VALUES];
        let person = &mut out[MOVENET_VALUES..2 * MOVENET_VALUES];
        for k in 0..17 {
            person[3 * k] = 0.5; // y
            person[3 * k + 1] = 0.25; // x
            person[3 * k + 2] = 0.9;
        }
        person[51..56].copy_from_slice(&[0.1, 0.2, 0.9, 0.4, 0.7]);
        out[4 * MOVENET_VALUES + 55] = 0.05; // under the threshold
        let d = decode_movenet(&out, &[1, 6, 56], &MoveNetConfig::default(), &lb, 640, 480).unwrap();
        assert_eq!(d.len(), 1);
        assert_eq!((d[0].keypoints[3].x, d[0].keypoints[3].y), (160.0, 240.0));
        assert_eq!(d[0].score, 0.7);
        let b = d[0].bbox;
        for (got, want) in b.iter().zip([128.0, 48.0, 256.0, 432.0]) {
            assert!((got - want).abs() < 1e-3, "{b:?}");
        }
        assert!(decode_movenet(&out, &[1, 6, 55], &MoveNetConfig::default(), &lb, 640, 480).is_err());
    }
}
