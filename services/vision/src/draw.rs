//! Skeletons drawn over a frame (for the README's figure and `diverwatch pose --draw`), with
//! plotters' bitmap backend on the frame's own pixels.

use diverwatch_proto::Detection2d;
use image::RgbImage;
use plotters::prelude::*;

/// Bones of COCO-17 (also the first 17 points of the diver layout).
pub const COCO_BONES: [(usize, usize); 16] =
    [(0, 1), (0, 2), (1, 3), (2, 4), (5, 6), (5, 7), (7, 9), (6, 8), (8, 10), (5, 11), (6, 12), (11, 12), (11, 13), (13, 15), (12, 14), (14, 16)];

/// A colour per track (or per detection), cycling.
fn palette(i: usize) -> RGBColor {
    const C: [RGBColor; 6] =
        [RGBColor(230, 25, 75), RGBColor(60, 180, 75), RGBColor(255, 225, 25), RGBColor(0, 130, 200), RGBColor(245, 130, 48), RGBColor(145, 30, 180)];
    C[i % C.len()]
}

/// Draws each detection (box, bones, joints) over `img`; keypoints under `min_confidence` are
/// left out. Detection `i` gets colour `colours[i]` of a six-colour palette (e.g. its track
/// identity), else colour `i`.
pub fn draw_detections(img: &mut RgbImage, detections: &[Detection2d], colours: Option<&[usize]>, min_confidence: f32) -> Result<(), String> {
    let (w, h) = img.dimensions();
    let thick = ((w.max(h) as f32 / 320.0).round() as u32).max(1);
    let root = BitMapBackend::with_buffer(img.as_mut(), (w, h)).into_drawing_area();
    let err = |e: DrawingAreaErrorKind<_>| format!("cannot draw: {e}");
    for (i, d) in detections.iter().enumerate() {
        let colour = palette(colours.and_then(|c| c.get(i).copied()).unwrap_or(i));
        let style = ShapeStyle::from(&colour).stroke_width(thick);
        let [x0, y0, x1, y1] = d.bbox.map(|v| v.round() as i32);
        root.draw(&Rectangle::new([(x0, y0), (x1, y1)], style)).map_err(err)?;
        let ok = |k: usize| d.keypoints.get(k).filter(|p| p.confidence >= min_confidence && p.x.is_finite() && p.y.is_finite());
        for &(a, b) in COCO_BONES.iter() {
            if let (Some(p), Some(q)) = (ok(a), ok(b)) {
                let line = PathElement::new(vec![(p.x.round() as i32, p.y.round() as i32), (q.x.round() as i32, q.y.round() as i32)], style);
                root.draw(&line).map_err(err)?;
            }
        }
        for k in 0..d.keypoints.len() {
            if let Some(p) = ok(k) {
                let centre = (p.x.round() as i32, p.y.round() as i32);
                root.draw(&Circle::new(centre, (thick + 2) as i32, ShapeStyle::from(&WHITE).filled())).map_err(err)?;
                root.draw(&Circle::new(centre, (thick + 1) as i32, ShapeStyle::from(&colour).filled())).map_err(err)?;
            }
        }
    }
    root.present().map_err(|e| format!("cannot draw: {e}"))
}
