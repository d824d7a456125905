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
        Letterbox { width, height, scale, pad_x: (width - inner_width) / 2, pad_y: (height - inner_height) / 2, inner_width, inner_height }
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
/// The bilinear resampling, separated, vertical pass first: for each output row the two source
/// rows are blended over their whole width (`p + wy (u - p)`, contiguous, so the compiler
/// vectorises it), then that blended row is sampled horizontally (`l + wx (r - l)`). The same
/// bilinear interpolation as the direct per-pixel formula up to float rounding
/// (`matches_the_direct_formula` below), at less than half its cost: the per-column gathers read
/// floats of one row instead of converting four bytes per channel. `put` gets each output row
/// (inside the letterbox, interleaved RGB) with its row index in the network input.
#[inline(always)]
fn resample(img: &RgbImage, lb: &Letterbox, mut put: impl FnMut(usize, &[f32])) {
    let (sw, sh) = img.dimensions();
    let tx = taps(lb.inner_width, sw, sw as f32 / lb.inner_width as f32);
    let ty = taps(lb.inner_height, sh, sh as f32 / lb.inner_height as f32);
    // Offsets of the two taps of every output column, in values of a row.
    let cols: Vec<(usize, usize, f32)> = tx.lo.iter().zip(&tx.hi).zip(&tx.w).map(|((&a, &b), &w)| (a as usize * 3, b as usize * 3, w)).collect();
    let raw = img.as_raw();
    let stride = sw as usize * 3;
    let mut blended = vec![0.0f32; stride];
    let mut out = vec![0.0f32; cols.len() * 3];
    for (dy, ((&y0, &y1), &wy)) in ty.lo.iter().zip(&ty.hi).zip(&ty.w).enumerate() {
        let r0 = &raw[y0 as usize * stride..][..stride];
        let r1 = &raw[y1 as usize * stride..][..stride];
        if wy == 0.0 {
            // The output row falls on a source row (every row of an integer downscale such as
            // 768 x 576 -> 256 x 192): `p + 0 (u - p)` is `p`, so sample that row directly
            // instead of blending all of it.
            for (o, &(a, b, wx)) in out.chunks_exact_mut(3).zip(&cols) {
                for c in 0..3 {
                    let l = r0[a + c] as f32;
                    o[c] = if wx == 0.0 { l } else { l + wx * (r0[b + c] as f32 - l) };
                }
            }
        } else {
            for ((v, &p), &u) in blended.iter_mut().zip(r0).zip(r1) {
                let p = p as f32;
                *v = p + wy * (u as f32 - p);
            }
            for (o, &(a, b, wx)) in out.chunks_exact_mut(3).zip(&cols) {
                let (l, r) = (&blended[a..a + 3], &blended[b..b + 3]);
                o[0] = l[0] + wx * (r[0] - l[0]);
                o[1] = l[1] + wx * (r[1] - l[1]);
                o[2] = l[2] + wx * (r[2] - l[2]);
            }
        }
        put(dy + lb.pad_y as usize, &out);
    }
}

/// Sizes `out` for the letterbox's `3 x width x height` values and writes `pad` into the padding
/// (`group` values per pixel run: 3 for interleaved NHWC, 1 for planar NCHW, whose three planes
/// have the same padding). The inside is left for the caller, which overwrites all of it: a
/// buffer reused frame after frame is not cleared again (at 512 x 384 that memset alone cost a
/// tenth of the fill).
fn prepare<T: Copy + PartialEq>(out: &mut Vec<T>, lb: &Letterbox, group: usize, pad: T) {
    let n = lb.width as usize * lb.height as usize * 3;
    if out.len() != n {
        out.clear();
        out.resize(n, pad);
        return;
    }
    let (w, h) = (lb.width as usize, lb.height as usize);
    let (x0, x1) = (lb.pad_x as usize, lb.pad_x as usize + lb.inner_width as usize);
    let (y0, y1) = (lb.pad_y as usize, lb.pad_y as usize + lb.inner_height as usize);
    let row = w * group;
    for (k, line) in out.chunks_exact_mut(row).enumerate() {
        let y = k % h;
        if y < y0 || y >= y1 {
            line.fill(pad);
        } else {
            line[..x0 * group].fill(pad);
            line[x1 * group..].fill(pad);
        }
    }
}

/// Fills `out` with the letterboxed frame as `[1, 3, height, width]` floats in [0, 1] (the
/// YOLOv8/YOLO11 input), padding with `pad / 255`.
pub fn fill_nchw_unit(img: &RgbImage, lb: &Letterbox, pad: u8, out: &mut Vec<f32>) {
    let plane = lb.width as usize * lb.height as usize;
    prepare(out, lb, 1, pad as f32 / 255.0);
    let (w, px0) = (lb.width as usize, lb.pad_x as usize);
    resample(img, lb, |y, row| {
        let start = y * w + px0;
        for (c, chunk) in out.chunks_exact_mut(plane).enumerate() {
            for (o, px) in chunk[start..start + row.len() / 3].iter_mut().zip(row.chunks_exact(3)) {
                *o = px[c] / 255.0;
            }
        }
    });
}

/// Fills `out` with the letterboxed frame as `[1, height, width, 3]` integers in 0..=255 (the
/// MoveNet input), padding with `pad`.
pub fn fill_nhwc_i32(img: &RgbImage, lb: &Letterbox, pad: u8, out: &mut Vec<i32>) {
    prepare(out, lb, 3, pad as i32);
    let (w, px0) = (lb.width as usize, lb.pad_x as usize);
    resample(img, lb, |y, row| {
        let start = (y * w + px0) * 3;
        // Values are in [0, 255]: adding a half and truncating rounds them (f32::round is a
        // libm call on baseline x86-64, three per pixel).
        for (o, &v) in out[start..start + row.len()].iter_mut().zip(row) {
            *o = (v + 0.5) as i32;
        }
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
    fn matches_the_direct_formula() {
        // The separated resampler against the direct per-pixel bilinear formula, on a 768 x 576
        // frame (vtest.avi's size) scaled into MoveNet's 512 x 384 and 256 x 192, YOLO's 640 and
        // an upscale:
        // equal up to float rounding (measured: at most 3e-5 of a level; an int32 value off by
        // one only where the value sits on a rounding boundary).
        let (sw, sh) = (768u32, 576u32);
        let data: Vec<u8> = (0..sw * sh * 3).map(|v| (v.wrapping_mul(2654435761) >> 24) as u8).collect();
        let img = RgbImage::from_raw(sw, sh, data).unwrap();
        // 256 x 192 is an exact third: every weight is 0, the rows are sampled, not blended.
        for lb in [
            Letterbox::fit_longer_side(sw, sh, 512, 32),
            Letterbox::fit_longer_side(sw, sh, 256, 32),
            Letterbox::fit(sw, sh, 640, 640),
            Letterbox::fit(sw, sh, 1000, 900),
        ] {
            let tx = taps(lb.inner_width, sw, sw as f32 / lb.inner_width as f32);
            let ty = taps(lb.inner_height, sh, sh as f32 / lb.inner_height as f32);
            let at = |x: u32, y: u32, c: usize| f64::from(img.get_pixel(x, y)[c]);
            let mut ints = Vec::new();
            fill_nhwc_i32(&img, &lb, 0, &mut ints);
            let mut floats = Vec::new();
            fill_nchw_unit(&img, &lb, 114, &mut floats);
            let plane = (lb.width * lb.height) as usize;
            let (mut worst, mut off_by_one) = (0.0f64, 0usize);
            for dy in 0..lb.inner_height as usize {
                for dx in 0..lb.inner_width as usize {
                    let (x0, x1, wx, y0, y1, wy) = (tx.lo[dx], tx.hi[dx], f64::from(tx.w[dx]), ty.lo[dy], ty.hi[dy], f64::from(ty.w[dy]));
                    for c in 0..3 {
                        let top = at(x0, y0, c) + wx * (at(x1, y0, c) - at(x0, y0, c));
                        let bottom = at(x0, y1, c) + wx * (at(x1, y1, c) - at(x0, y1, c));
                        let v = top + wy * (bottom - top);
                        let i = (dy + lb.pad_y as usize) * lb.width as usize + dx + lb.pad_x as usize;
                        worst = worst.max((f64::from(floats[c * plane + i]) * 255.0 - v).abs());
                        let want = (v + 0.5).floor() as i32;
                        assert!((ints[i * 3 + c] - want).abs() <= 1, "{lb:?} ({dx}, {dy}) channel {c}: {} vs {v}", ints[i * 3 + c]);
                        off_by_one += usize::from(ints[i * 3 + c] != want);
                    }
                }
            }
            let n = (lb.inner_width * lb.inner_height * 3) as usize;
            eprintln!("{lb:?}: worst {worst:e} levels, {off_by_one} of {n} int values off by one");
            assert!(worst < 1e-3, "{lb:?}: {worst}");
            assert!(off_by_one * 1000 < n, "{lb:?}: {off_by_one} of {n}");
        }
    }

    #[test]
    fn a_reused_buffer_gives_what_a_fresh_one_does() {
        // The padding is rewritten, the inside overwritten: the previous frame leaves no trace.
        let frame = |seed: u32| RgbImage::from_raw(60, 40, (0..60 * 40 * 3).map(|v: u32| (v.wrapping_mul(seed) >> 3) as u8).collect()).unwrap();
        let (a, b) = (frame(2654435761), frame(40503));
        for lb in [Letterbox::fit(60, 40, 64, 64), Letterbox::fit(60, 40, 96, 32), Letterbox::fit(60, 40, 60, 40)] {
            let (mut reused, mut fresh) = (Vec::new(), Vec::new());
            fill_nhwc_i32(&a, &lb, 7, &mut reused);
            reused.iter_mut().for_each(|v| *v = -1);
            fill_nhwc_i32(&b, &lb, 7, &mut reused);
            fill_nhwc_i32(&b, &lb, 7, &mut fresh);
            assert_eq!(reused, fresh, "{lb:?}");
            let (mut reused, mut fresh) = (Vec::new(), Vec::new());
            fill_nchw_unit(&a, &lb, 114, &mut reused);
            reused.iter_mut().for_each(|v| *v = -1.0);
            fill_nchw_unit(&b, &lb, 114, &mut reused);
            fill_nchw_unit(&b, &lb, 114, &mut fresh);
            assert_eq!(reused, fresh, "{lb:?}");
        }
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
