//! Letterboxing: a frame of any size scaled (aspect kept) into a network input and padded, and
//! the map from network pixels back to frame pixels. The fill functions resample bilinearly
//! (half-pixel centres, as OpenCV's `INTER_LINEAR`) straight into the tensor layout the network
//! wants, in one pass: no intermediate resized image.

use image::RgbImage;

/// How a frame sits inside a network input of `width x height`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Letterbox {
    /// Network input width, pixels.
    pub width: u32,
    /// Network input height, pixels.
    pub height: u32,
    /// Frame pixels to network pixels.
    pub scale: f32,
    /// Left padding, network pixels.
    pub pad_x: u32,
    /// Top padding, network pixels.
    pub pad_y: u32,
    /// Scaled frame width inside the input, network pixels.
    pub inner_width: u32,
    /// Scaled frame height inside the input, network pixels.
    pub inner_height: u32,
}

impl Letterbox {
    /// Fits a `frame_w x frame_h` frame into a `width x height` input, centred (the padding split
    /// as evenly as whole pixels allow, the extra pixel going right and bottom).
    pub fn fit(frame_w: u32, frame_h: u32, width: u32, height: u32) -> Letterbox {
        let (fw, fh) = (frame_w.max(1) as f32, frame_h.max(1) as f32);
        let scale = (width as f32 / fw).min(height as f32 / fh);
        let inner_width = ((fw * scale).round() as u32).clamp(1, width.max(1));
        let inner_height = ((fh * scale).round() as u32).clamp(1, height.max(1));
        Letterbox {
            width,
            height,
            scale,
            pad_x: (width - inner_width) / 2,
            pad_y: (height - inner_height) / 2,
            inner_width,
            inner_height,
        }
    }

    /// The input size for a network that takes any size that is a multiple of `multiple`: the
    /// longer side of the frame becomes `longer` (rounded up to the multiple), the shorter one
    /// keeps the aspect and is rounded up to the multiple.
    pub fn fit_longer_side(frame_w: u32, frame_h: u32, longer: u32, multiple: u32) -> Letterbox {
        let m = multiple.max(1);
        let up = |v: f32| ((v / m as f32).ceil() as u32).max(1) * m;
        let longer = up(longer as f32);
        let (fw, fh) = (frame_w.max(1) as f32, frame_h.max(1) as f32);
        let (w, h) = if fw >= fh { (longer, up(fh * longer as f32 / fw)) } else { (up(fw * longer as f32 / fh), longer) };
        Letterbox::fit(frame_w, frame_h, w, h)
    }

    /// Network pixel coordinates to frame pixel coordinates.
    pub fn to_frame(&self, x: f32, y: f32) -> [f32; 2] {
        [(x - self.pad_x as f32) / self.scale, (y - self.pad_y as f32) / self.scale]
    }

    /// Frame pixel coordinates to network pixel coordinates.
    pub fn to_input(&self, x: f32, y: f32) -> [f32; 2] {
        [x * self.scale + self.pad_x as f32, y * self.scale + self.pad_y as f32]
    }
}

/// One axis of the bilinear resampling: for every output pixel inside the frame area, the two
/// source indices and the weight of the second.
struct Taps {
    lo: Vec<u32>,
    hi: Vec<u32>,
    w: Vec<f32>,
}

fn taps(inner: u32, src: u32, scale_src_per_dst: f32) -> Taps {
    let max = src.saturating_sub(1);
    let mut t = Taps { lo: Vec::with_capacity(inner as usize), hi: Vec::with_capacity(inner as usize), w: Vec::with_capacity(inner as usize) };
    for d in 0..inner {
        let s = ((d as f32 + 0.5) * scale_src_per_dst - 0.5).max(0.0);
        let lo = (s.floor() as u32).min(max);
        let hi = (lo + 1).min(max);
        t.lo.push(lo);
        t.hi.push(hi);
        t.w.push(if hi == lo { 0.0 } else { s - lo as f32 });
    }
    t
}

/// Calls `put(dst_x, dst_y, [r, g, b])` for every pixel of the scaled frame area (padding is the
/// caller's, written beforehand).
#[inline(always)]
fn resample(img: &RgbImage, lb: &Letterbox, mut put: impl FnMut(usize, usize, [f32; 3])) {
    let (sw, sh) = img.dimensions();
    let tx = taps(lb.inner_width, sw, sw as f32 / lb.inner_width as f32);
    let ty = taps(lb.inner_height, sh, sh as f32 / lb.inner_height as f32);
    // Byte offsets of the two taps of every output column.
    let cols: Vec<(usize, usize, f32)> = tx.lo.iter().zip(&tx.hi).zip(&tx.w).map(|((&a, &b), &w)| (a as usize * 3, b as usize * 3, w)).collect();
    let raw = img.as_raw();
    let stride = sw as usize * 3;
    let (px0, py0) = (lb.pad_x as usize, lb.pad_y as usize);
    for (dy, ((&y0, &y1), &wy)) in ty.lo.iter().zip(&ty.hi).zip(&ty.w).enumerate() {
        let r0 = &raw[y0 as usize * stride..][..stride];
        let r1 = &raw[y1 as usize * stride..][..stride];
        for (dx, &(a, b, wx)) in cols.iter().enumerate() {
            let (p, q, u, v) = (&r0[a..a + 3], &r0[b..b + 3], &r1[a..a + 3], &r1[b..b + 3]);
            let lerp = |c: usize| {
                let top = p[c] as f32 + wx * (q[c] as f32 - p[c] as f32);
                let bottom = u[c] as f32 + wx * (v[c] as f32 - u[c] as f32);
                top + wy * (bottom - top)
            };
            put(dx + px0, dy + py0, [lerp(0), lerp(1), lerp(2)]);
        }
    }
}

/// Fills `out` with the letterboxed frame as `[1, 3, height, width]` floats in [0, 1] (the
/// YOLOv8/YOLO11 input), padding with `pad / 255`.
pub fn fill_nchw_unit(img: &RgbImage, lb: &Letterbox, pad: u8, out: &mut Vec<f32>) {
    let plane = lb.width as usize * lb.height as usize;
    out.clear();
    out.resize(plane * 3, pad as f32 / 255.0);
    let w = lb.width as usize;
    resample(img, lb, |x, y, px| {
        let i = y * w + x;
        out[i] = px[0] / 255.0;
        out[plane + i] = px[1] / 255.0;
        out[2 * plane + i] = px[2] / 255.0;
    });
}

/// Fills `out` with the letterboxed frame as `[1, height, width, 3]` integers in 0..=255 (the
/// MoveNet input), padding with `pad`.
pub fn fill_nhwc_i32(img: &RgbImage, lb: &Letterbox, pad: u8, out: &mut Vec<i32>) {
    let n = lb.width as usize * lb.height as usize * 3;
    out.clear();
    out.resize(n, pad as i32);
    let w = lb.width as usize;
    resample(img, lb, |x, y, px| {
        let i = (y * w + x) * 3;
        // Values are in [0, 255]: adding a half and truncating rounds them (f32::round is a
        // libm call on baseline x86-64, three per pixel).
        out[i] = (px[0] + 0.5) as i32;
        out[i + 1] = (px[1] + 0.5) as i32;
        out[i + 2] = (px[2] + 0.5) as i32;
    });
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wide_frame_pads_top_and_bottom() {
        // 1280 x 720 into 640 x 640: scale 0.5, 640 x 360 inside, 140 rows of padding above.
        let lb = Letterbox::fit(1280, 720, 640, 640);
        assert_eq!((lb.scale, lb.inner_width, lb.inner_height, lb.pad_x, lb.pad_y), (0.5, 640, 360, 0, 140));
        assert_eq!(lb.to_frame(320.0, 140.0), [640.0, 0.0]);
        assert_eq!(lb.to_input(1280.0, 720.0), [640.0, 500.0]);
        let tall = Letterbox::fit(480, 640, 640, 640);
        assert_eq!((tall.scale, tall.inner_width, tall.pad_x, tall.pad_y), (1.0, 480, 80, 0));
    }

    #[test]
    fn longer_side_rounds_to_the_multiple() {
        // 640 x 480 with the longer side 256: 256 x 192, both multiples of 32, no padding.
        let lb = Letterbox::fit_longer_side(640, 480, 256, 32);
        assert_eq!((lb.width, lb.height, lb.pad_x, lb.pad_y), (256, 192, 0, 0));
        // 548 x 342 (messi5.jpg): 256 x 159.7 -> 256 x 160, 160 rows, almost no padding.
        let lb = Letterbox::fit_longer_side(548, 342, 256, 32);
        assert_eq!((lb.width, lb.height), (256, 160));
        assert!(lb.pad_y <= 1, "{lb:?}");
        // Portrait frames keep the longer side vertical.
        let lb = Letterbox::fit_longer_side(342, 548, 256, 32);
        assert_eq!((lb.width, lb.height), (160, 256));
    }

    #[test]
    fn upscaling_by_two_interpolates_between_pixels() {
        // A 2 x 1 image (black, white) scaled by 2 into 4 x 4: row 1 and 2 are the image, rows 0
        // and 3 padding. Half-pixel centres: outputs at source x = -0.25, 0.25, 0.75, 1.25 ->
        // clamped 0, 0.25, 0.75, 1 of the way from black to white.
        let img = RgbImage::from_raw(2, 1, vec![0, 0, 0, 255, 255, 255]).unwrap();
        let lb = Letterbox::fit(2, 1, 4, 4);
        assert_eq!((lb.scale, lb.pad_y, lb.inner_height), (2.0, 1, 2));
        let mut t = Vec::new();
        fill_nhwc_i32(&img, &lb, 114, &mut t);
        let row = |y: usize| -> Vec<i32> { (0..4).map(|x| t[(y * 4 + x) * 3]).collect() };
        assert_eq!(row(0), vec![114; 4]);
        assert_eq!(row(1), vec![0, 64, 191, 255]);
        assert_eq!(row(2), vec![0, 64, 191, 255]);
        assert_eq!(row(3), vec![114; 4]);
        let mut f = Vec::new();
        fill_nchw_unit(&img, &lb, 114, &mut f);
        assert_eq!(f.len(), 3 * 16);
        assert!((f[4 + 1] - 63.75 / 255.0).abs() < 1e-6);
        assert!((f[16 + 4 + 3] - 1.0).abs() < 1e-6, "green plane");
        assert!((f[2 * 16] - 114.0 / 255.0).abs() < 1e-6, "blue plane padding");
    }

    #[test]
    fn same_size_copies_exactly() {
        let data: Vec<u8> = (0..(5 * 3 * 3)).map(|v| (v * 7 % 256) as u8).collect();
        let img = RgbImage::from_raw(5, 3, data.clone()).unwrap();
        let lb = Letterbox::fit(5, 3, 5, 3);
        let mut t = Vec::new();
        fill_nhwc_i32(&img, &lb, 0, &mut t);
        assert_eq!(t, data.iter().map(|&v| v as i32).collect::<Vec<_>>());
    }
}
