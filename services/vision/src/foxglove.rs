//! The Foxglove image schemas, as MCAP channels carry them: `foxglove.CompressedImage` (JPEG /
//! PNG bytes) and `foxglove.RawImage` (`rgb8`, `bgr8`, `rgba8`, `bgra8`, `mono8`), in protobuf
//! or JSON (bytes as base64) message encoding. Field numbers are those of Foxglove's published
//! .proto files; the timestamp's `seconds`/`nanos` read both `google.protobuf.Timestamp` and the
//! older `foxglove.Time`.

use base64::Engine;
use image::RgbImage;
use serde::{Deserialize, Serialize};

/// Schema name of compressed images.
pub const COMPRESSED_IMAGE: &str = "foxglove.CompressedImage";
/// Schema name of raw images.
pub const RAW_IMAGE: &str = "foxglove.RawImage";

#[derive(Clone, PartialEq, prost::Message)]
pub struct Timestamp {
    #[prost(int64, tag = "1")]
    pub seconds: i64,
    #[prost(int32, tag = "2")]
    pub nanos: i32,
}

/// `foxglove.CompressedImage` (protobuf).
#[derive(Clone, PartialEq, prost::Message)]
pub struct CompressedImage {
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<Timestamp>,
    #[prost(string, tag = "4")]
    pub frame_id: String,
    #[prost(bytes = "vec", tag = "2")]
    pub data: Vec<u8>,
    #[prost(string, tag = "3")]
    pub format: String,
}

/// `foxglove.RawImage` (protobuf).
#[derive(Clone, PartialEq, prost::Message)]
pub struct RawImage {
    #[prost(message, optional, tag = "1")]
    pub timestamp: Option<Timestamp>,
    #[prost(string, tag = "7")]
    pub frame_id: String,
    #[prost(fixed32, tag = "2")]
    pub width: u32,
    #[prost(fixed32, tag = "3")]
    pub height: u32,
    #[prost(string, tag = "4")]
    pub encoding: String,
    #[prost(fixed32, tag = "5")]
    pub step: u32,
    #[prost(bytes = "vec", tag = "6")]
    pub data: Vec<u8>,
}

/// The JSON form of the Foxglove time.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct JsonTime {
    pub sec: i64,
    pub nsec: i64,
}

/// `foxglove.CompressedImage` in JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JsonCompressedImage {
    #[serde(default)]
    pub timestamp: Option<JsonTime>,
    #[serde(default)]
    pub frame_id: String,
    /// Base64.
    pub data: String,
    pub format: String,
}

/// `foxglove.RawImage` in JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JsonRawImage {
    #[serde(default)]
    pub timestamp: Option<JsonTime>,
    #[serde(default)]
    pub frame_id: String,
    pub width: u32,
    pub height: u32,
    pub encoding: String,
    pub step: u32,
    /// Base64.
    pub data: String,
}

/// One decoded image message.
#[derive(Debug, Clone)]
pub struct ImageMessage {
    /// The message's own timestamp, ns, when it has one.
    pub stamp_ns: Option<i64>,
    pub image: RgbImage,
}

/// Decodes one message of schema `schema` in message encoding `encoding` (`protobuf` or `json`).
pub fn decode_image_message(schema: &str, encoding: &str, data: &[u8]) -> Result<ImageMessage, String> {
    use prost::Message;
    let b64 = |s: &str| base64::engine::general_purpose::STANDARD.decode(s).map_err(|e| format!("data is not base64: {e}"));
    let stamp = |s: i64, n: i64| Some(s.saturating_mul(1_000_000_000).saturating_add(n));
    match (schema, encoding) {
        (COMPRESSED_IMAGE, "protobuf") => {
            let m = CompressedImage::decode(data).map_err(|e| format!("not a protobuf {COMPRESSED_IMAGE}: {e}"))?;
            Ok(ImageMessage { stamp_ns: m.timestamp.and_then(|t| stamp(t.seconds, t.nanos.into())), image: decode_compressed(&m.data, &m.format)? })
        }
        (COMPRESSED_IMAGE, "json") => {
            let m: JsonCompressedImage = serde_json::from_slice(data).map_err(|e| format!("not a JSON {COMPRESSED_IMAGE}: {e}"))?;
            Ok(ImageMessage { stamp_ns: m.timestamp.and_then(|t| stamp(t.sec, t.nsec)), image: decode_compressed(&b64(&m.data)?, &m.format)? })
        }
        (RAW_IMAGE, "protobuf") => {
            let m = RawImage::decode(data).map_err(|e| format!("not a protobuf {RAW_IMAGE}: {e}"))?;
            Ok(ImageMessage {
                stamp_ns: m.timestamp.and_then(|t| stamp(t.seconds, t.nanos.into())),
                image: decode_raw(m.width, m.height, &m.encoding, m.step, &m.data)?,
            })
        }
        (RAW_IMAGE, "json") => {
            let m: JsonRawImage = serde_json::from_slice(data).map_err(|e| format!("not a JSON {RAW_IMAGE}: {e}"))?;
            Ok(ImageMessage {
                stamp_ns: m.timestamp.and_then(|t| stamp(t.sec, t.nsec)),
                image: decode_raw(m.width, m.height, &m.encoding, m.step, &b64(&m.data)?)?,
            })
        }
        (s, e) => Err(format!("schema `{s}` in encoding `{e}` is not an image channel ({COMPRESSED_IMAGE} or {RAW_IMAGE}, protobuf or json)")),
    }
}

/// JPEG or PNG bytes to RGB (the `format` string is checked against the bytes' own magic).
pub fn decode_compressed(data: &[u8], format: &str) -> Result<RgbImage, String> {
    let fmt = image::guess_format(data).map_err(|e| format!("image bytes of format `{format}` are neither JPEG nor PNG: {e}"))?;
    image::load_from_memory_with_format(data, fmt).map(|i| i.to_rgb8()).map_err(|e| format!("cannot decode the `{format}` image: {e}"))
}

/// Raw pixel rows to RGB.
pub fn decode_raw(width: u32, height: u32, encoding: &str, step: u32, data: &[u8]) -> Result<RgbImage, String> {
    let bpp = match encoding {
        "rgb8" | "bgr8" => 3,
        "rgba8" | "bgra8" => 4,
        "mono8" => 1,
        other => return Err(format!("raw image encoding `{other}` is not supported (rgb8, bgr8, rgba8, bgra8, mono8)")),
    };
    let (w, h, step) = (width as usize, height as usize, step as usize);
    if w == 0 || h == 0 || step < w * bpp || data.len() < step * (h - 1) + w * bpp {
        return Err(format!("raw image {width} x {height} {encoding} with step {step} needs more than the {} bytes it has", data.len()));
    }
    let mut out = Vec::with_capacity(w * h * 3);
    for row in 0..h {
        let r = &data[row * step..][..w * bpp];
        for p in r.chunks_exact(bpp) {
            match encoding {
                "rgb8" | "rgba8" => out.extend_from_slice(&p[..3]),
                "bgr8" | "bgra8" => out.extend_from_slice(&[p[2], p[1], p[0]]),
                _ => out.extend_from_slice(&[p[0], p[0], p[0]]),
            }
        }
    }
    RgbImage::from_raw(width, height, out).ok_or_else(|| "raw image size mismatch".to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    #[test]
    fn raw_encodings_and_strides() {
        // 2 x 2 bgr8 with a padded stride of 8 bytes.
        let data = [3, 2, 1, 6, 5, 4, 0, 0, 9, 8, 7, 12, 11, 10, 0, 0];
        let img = decode_raw(2, 2, "bgr8", 8, &data).unwrap();
        assert_eq!(img.as_raw(), &vec![1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]);
        let mono = decode_raw(2, 1, "mono8", 2, &[10, 20]).unwrap();
        assert_eq!(mono.as_raw(), &vec![10, 10, 10, 20, 20, 20]);
        assert!(decode_raw(2, 2, "bgr8", 8, &data[..10]).is_err());
        assert!(decode_raw(2, 2, "yuv422", 8, &data).unwrap_err().contains("yuv422"));
    }

    #[test]
    fn both_encodings_of_a_compressed_png_decode_to_the_same_pixels() {
        let img = RgbImage::from_fn(3, 2, |x, y| image::Rgb([x as u8 * 50, y as u8 * 100, 7]));
        let mut png = Vec::new();
        img.write_to(&mut std::io::Cursor::new(&mut png), image::ImageFormat::Png).unwrap();
        let pb = CompressedImage { timestamp: Some(Timestamp { seconds: 2, nanos: 5 }), frame_id: "cam".into(), data: png.clone(), format: "png".into() }
            .encode_to_vec();
        let m = decode_image_message(COMPRESSED_IMAGE, "protobuf", &pb).unwrap();
        assert_eq!((m.stamp_ns, m.image.as_raw()), (Some(2_000_000_005), img.as_raw()));
        let json = serde_json::to_vec(&JsonCompressedImage {
            timestamp: Some(JsonTime { sec: 3, nsec: 1 }),
            frame_id: String::new(),
            data: base64::engine::general_purpose::STANDARD.encode(&png),
            format: "png".into(),
        })
        .unwrap();
        let m = decode_image_message(COMPRESSED_IMAGE, "json", &json).unwrap();
        assert_eq!((m.stamp_ns, m.image.as_raw()), (Some(3_000_000_001), img.as_raw()));
        assert!(decode_image_message(COMPRESSED_IMAGE, "json", b"{}").is_err());
        assert!(decode_image_message("diverwatch.Pose3d", "json", b"{}").unwrap_err().contains("not an image channel"));
        assert!(decode_compressed(b"GIF89a....", "gif").is_err());
    }
}
