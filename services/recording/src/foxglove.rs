//! Display channels in Foxglove's own schemas, so Foxglove and Lichtblick draw a recording
//! without plugins: the 3D skeleton of a [`Pose3d`] as a `foxglove.SceneUpdate` (a sphere at
//! each joint, a line for each bone), the 2D keypoints of a [`TrackedPose2d`] or
//! [`Detections2d`] as `foxglove.ImageAnnotations` (points coloured by confidence, bones, a
//! label), and a camera frame that carries image bytes as a `foxglove.CompressedImage`.
//!
//! Messages are JSON with a JSON Schema (schema encoding `jsonschema`), fields named as in
//! Foxglove's schema definitions (<https://docs.foxglove.dev/docs/visualization/message-schemas>).
//! The schemas are generated from the types below and shipped in `services/recording/schemas/`.
//! Conversions are pure: a message in, a display message out.

use diverwatch_core::layout::KeypointLayout;
use diverwatch_proto::{ChannelSpec, Detections2d, KeyExpr, Keypoint2d, Pose3d, PoseFrame, PoseSource, Topic, TrackedPose2d};
use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use std::sync::OnceLock;

/// Bones of the 12 canonical joints (canonical indices, `diverwatch_core::layout` order):
/// shoulders, arms, torso sides, hips, legs.
pub const SKELETON: [(usize, usize); 12] = [(0, 1), (0, 2), (2, 4), (1, 3), (3, 5), (0, 6), (1, 7), (6, 7), (6, 8), (8, 10), (7, 9), (9, 11)];

/// Diameter of a joint's sphere, m.
const JOINT_DIAMETER_M: f64 = 0.06;
/// Thickness of a bone's line, m.
const BONE_THICKNESS_M: f64 = 0.02;
/// A skeleton not updated for this long disappears (a diver who left the view).
const SKELETON_LIFETIME_NS: i64 = 1_000_000_000;

/// Foxglove's `time`: seconds and nanoseconds since the epoch.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Time {
    pub sec: u32,
    pub nsec: u32,
}

impl Time {
    /// From a log time in ns (negative times clamp to 0; past 2106 to the last second).
    pub fn from_ns(ns: i64) -> Time {
        let ns = ns.max(0);
        Time { sec: u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX), nsec: (ns % 1_000_000_000) as u32 }
    }
}

/// Foxglove's `duration`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct Duration {
    pub sec: i32,
    pub nsec: u32,
}

impl Duration {
    pub fn from_ns(ns: i64) -> Duration {
        Duration { sec: i32::try_from(ns.div_euclid(1_000_000_000)).unwrap_or(i32::MAX), nsec: ns.rem_euclid(1_000_000_000) as u32 }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Vector3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Point3 {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Point2 {
    pub x: f64,
    pub y: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Quaternion {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub w: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Pose {
    pub position: Vector3,
    pub orientation: Quaternion,
}

impl Pose {
    pub const IDENTITY: Pose = Pose { position: Vector3 { x: 0.0, y: 0.0, z: 0.0 }, orientation: Quaternion { x: 0.0, y: 0.0, z: 0.0, w: 1.0 } };
}

/// RGBA, each in [0, 1].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct Color {
    pub r: f64,
    pub g: f64,
    pub b: f64,
    pub a: f64,
}

impl Color {
    /// Red (confidence 0) to green (confidence 1).
    pub fn confidence(c: f32) -> Color {
        let c = f64::from(c).clamp(0.0, 1.0);
        Color { r: 1.0 - c, g: c, b: 0.2, a: 1.0 }
    }
    pub const WHITE: Color = Color { r: 1.0, g: 1.0, b: 1.0, a: 1.0 };
    pub const BONE: Color = Color { r: 0.3, g: 0.7, b: 1.0, a: 1.0 };
    pub const CLEAR: Color = Color { r: 0.0, g: 0.0, b: 0.0, a: 0.0 };
    pub const LABEL_BACKGROUND: Color = Color { r: 0.0, g: 0.0, b: 0.0, a: 0.6 };
}

#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize, JsonSchema)]
pub struct KeyValuePair {
    pub key: String,
    pub value: String,
}

/// A sphere (or ellipsoid) in a scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SpherePrimitive {
    pub pose: Pose,
    /// Diameter along each axis.
    pub size: Vector3,
    pub color: Color,
}

/// `LinePrimitive.type`: 0 line strip, 1 line loop, 2 line list.
pub const LINE_LIST: u8 = 2;

/// Points joined by lines in a scene.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LinePrimitive {
    /// 0 LINE_STRIP, 1 LINE_LOOP, 2 LINE_LIST.
    #[serde(rename = "type")]
    pub line_type: u8,
    pub pose: Pose,
    pub thickness: f64,
    pub scale_invariant: bool,
    pub points: Vec<Point3>,
    pub color: Color,
    pub colors: Vec<Color>,
    pub indices: Vec<u32>,
}

/// One visual element of a scene. The primitive kinds this recorder never draws are empty
/// arrays of any shape.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SceneEntity {
    pub timestamp: Time,
    pub frame_id: String,
    /// An entity replaces any earlier one with the same id on the same topic.
    pub id: String,
    /// Removed this long after `timestamp` unless replaced; zero keeps it.
    pub lifetime: Duration,
    pub frame_locked: bool,
    pub metadata: Vec<KeyValuePair>,
    pub arrows: Vec<serde_json::Value>,
    pub cubes: Vec<serde_json::Value>,
    pub spheres: Vec<SpherePrimitive>,
    pub cylinders: Vec<serde_json::Value>,
    pub lines: Vec<LinePrimitive>,
    pub triangles: Vec<serde_json::Value>,
    pub texts: Vec<serde_json::Value>,
    pub models: Vec<serde_json::Value>,
}

/// Removes entities: type 0 the one with `id`, 1 all of the topic.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct SceneEntityDeletion {
    pub timestamp: Time,
    #[serde(rename = "type")]
    pub deletion_type: u8,
    pub id: String,
}

/// `foxglove.SceneUpdate`: entities to add or replace in the 3D panel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(title = "foxglove.SceneUpdate")]
pub struct SceneUpdate {
    pub deletions: Vec<SceneEntityDeletion>,
    pub entities: Vec<SceneEntity>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct CircleAnnotation {
    pub timestamp: Time,
    pub position: Point2,
    pub diameter: f64,
    pub thickness: f64,
    pub fill_color: Color,
    pub outline_color: Color,
}

/// `PointsAnnotation.type`: 0 unknown, 1 points, 2 line loop, 3 line strip, 4 line list.
pub const POINTS: u8 = 1;
pub const POINTS_LINE_LIST: u8 = 4;

/// Points (or lines through them) drawn over an image, in pixels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct PointsAnnotation {
    pub timestamp: Time,
    /// 1 POINTS, 2 LINE_LOOP, 3 LINE_STRIP, 4 LINE_LIST.
    #[serde(rename = "type")]
    pub points_type: u8,
    pub points: Vec<Point2>,
    pub outline_color: Color,
    /// Per point (POINTS) or per segment (lines).
    pub outline_colors: Vec<Color>,
    pub fill_color: Color,
    pub thickness: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct TextAnnotation {
    pub timestamp: Time,
    /// Bottom-left of the text, pixels.
    pub position: Point2,
    pub text: String,
    pub font_size: f64,
    pub text_color: Color,
    pub background_color: Color,
}

/// `foxglove.ImageAnnotations`: drawn over the camera image in the Image panel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(title = "foxglove.ImageAnnotations")]
pub struct ImageAnnotations {
    pub circles: Vec<CircleAnnotation>,
    pub points: Vec<PointsAnnotation>,
    pub texts: Vec<TextAnnotation>,
}

/// `foxglove.CompressedImage`: a JPEG, PNG, WebP or AVIF image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, JsonSchema)]
#[schemars(title = "foxglove.CompressedImage")]
pub struct CompressedImage {
    pub timestamp: Time,
    pub frame_id: String,
    /// The encoded image, base64 in JSON.
    #[schemars(extend("contentEncoding" = "base64"))]
    pub data: String,
    /// `jpeg`, `png`, `webp` or `avif`.
    pub format: String,
}

/// Which Foxglove schema a display message has.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum DisplayKind {
    SceneUpdate,
    ImageAnnotations,
    CompressedImage,
}

fn schema_json<T: JsonSchema>() -> String {
    let generator = schemars::generate::SchemaSettings::draft07().with(|s| s.inline_subschemas = true).into_generator();
    let schema = generator.into_root_schema_for::<T>();
    // A derived schema always serialises.
    serde_json::to_string_pretty(&schema).unwrap_or_else(|_| "{}".to_string())
}

impl DisplayKind {
    pub const ALL: [DisplayKind; 3] = [DisplayKind::SceneUpdate, DisplayKind::ImageAnnotations, DisplayKind::CompressedImage];

    /// The schema name, exactly as Foxglove recognises it.
    pub fn schema_name(self) -> &'static str {
        match self {
            DisplayKind::SceneUpdate => "foxglove.SceneUpdate",
            DisplayKind::ImageAnnotations => "foxglove.ImageAnnotations",
            DisplayKind::CompressedImage => "foxglove.CompressedImage",
        }
    }

    /// The JSON Schema (generated once, then cached).
    pub fn schema(self) -> &'static str {
        static SCENE: OnceLock<String> = OnceLock::new();
        static ANNOTATIONS: OnceLock<String> = OnceLock::new();
        static IMAGE: OnceLock<String> = OnceLock::new();
        match self {
            DisplayKind::SceneUpdate => SCENE.get_or_init(schema_json::<SceneUpdate>),
            DisplayKind::ImageAnnotations => ANNOTATIONS.get_or_init(schema_json::<ImageAnnotations>),
            DisplayKind::CompressedImage => IMAGE.get_or_init(schema_json::<CompressedImage>),
        }
    }

    pub fn channel_spec(self) -> ChannelSpec {
        ChannelSpec { schema_name: self.schema_name(), schema_json: self.schema().to_string() }
    }
}

/// A display message, JSON-encoded.
#[derive(Debug, Clone, PartialEq)]
pub struct Display {
    pub kind: DisplayKind,
    pub json: Vec<u8>,
}

/// The topic of the display channel beside `topic`.
pub fn display_topic(topic: &str) -> String {
    format!("{topic}/foxglove")
}

fn finite3(p: &[f64; 3]) -> bool {
    p.iter().all(|v| v.is_finite())
}

/// The skeleton of a 3D pose: one entity `diver/<track>` (or `diver/<track>/truth`) in the
/// pose's frame (`camera` or `world`), a sphere per joint coloured by its confidence, a line
/// list of the bones whose two ends are known. Joints that are not finite are left out.
pub fn scene_update(p: &Pose3d) -> SceneUpdate {
    let truth = p.source == PoseSource::Truth;
    let known = |i: usize| p.joints.get(i).is_some_and(finite3) && p.confidence.get(i).is_none_or(|&c| c > 0.0);
    let spheres = (0..p.joints.len())
        .filter(|&i| known(i))
        .map(|i| {
            let [x, y, z] = p.joints[i];
            SpherePrimitive {
                pose: Pose { position: Vector3 { x, y, z }, ..Pose::IDENTITY },
                size: Vector3 { x: JOINT_DIAMETER_M, y: JOINT_DIAMETER_M, z: JOINT_DIAMETER_M },
                color: Color::confidence(p.confidence.get(i).copied().unwrap_or(1.0)),
            }
        })
        .collect();
    let mut points = Vec::new();
    for &(a, b) in SKELETON.iter().filter(|&&(a, b)| known(a) && known(b)) {
        for j in [a, b] {
            let [x, y, z] = p.joints[j];
            points.push(Point3 { x, y, z });
        }
    }
    let lines = if points.is_empty() {
        Vec::new()
    } else {
        vec![LinePrimitive {
            line_type: LINE_LIST,
            pose: Pose::IDENTITY,
            thickness: BONE_THICKNESS_M,
            scale_invariant: false,
            points,
            color: if truth { Color::WHITE } else { Color::BONE },
            colors: Vec::new(),
            indices: Vec::new(),
        }]
    };
    let source = serde_json::to_value(p.source).ok().and_then(|v| v.as_str().map(str::to_string)).unwrap_or_default();
    SceneUpdate {
        deletions: Vec::new(),
        entities: vec![SceneEntity {
            timestamp: Time::from_ns(p.header.capture_ns),
            frame_id: match p.frame {
                PoseFrame::Camera => "camera".into(),
                PoseFrame::World => "world".into(),
            },
            id: if truth { format!("diver/{}/truth", p.track_id) } else { format!("diver/{}", p.track_id) },
            lifetime: Duration::from_ns(SKELETON_LIFETIME_NS),
            frame_locked: false,
            metadata: vec![
                KeyValuePair { key: "robot".into(), value: p.header.robot.clone() },
                KeyValuePair { key: "track".into(), value: p.track_id.to_string() },
                KeyValuePair { key: "source".into(), value: source },
            ],
            arrows: Vec::new(),
            cubes: Vec::new(),
            spheres,
            cylinders: Vec::new(),
            lines,
            triangles: Vec::new(),
            texts: Vec::new(),
            models: Vec::new(),
        }],
    }
}

/// One person's keypoints over the image: the points with confidence > 0 coloured by
/// confidence, the bones (when the layout is known) whose two ends are visible, and `label`
/// at the top-left of the box.
fn annotate(out: &mut ImageAnnotations, t: Time, layout: &str, bbox: [f32; 4], keypoints: &[Keypoint2d], label: String) {
    let visible = |k: &Keypoint2d| k.confidence > 0.0 && k.x.is_finite() && k.y.is_finite();
    let (points, colors): (Vec<Point2>, Vec<Color>) =
        keypoints.iter().filter(|k| visible(k)).map(|k| (Point2 { x: f64::from(k.x), y: f64::from(k.y) }, Color::confidence(k.confidence))).unzip();
    if !points.is_empty() {
        out.points.push(PointsAnnotation {
            timestamp: t,
            points_type: POINTS,
            points,
            outline_color: Color::WHITE,
            outline_colors: colors,
            fill_color: Color::CLEAR,
            thickness: 4.0,
        });
    }
    if let Ok(canonical) = KeypointLayout::by_name(layout).and_then(|l| l.to_canonical(keypoints)) {
        let bones: Vec<Point2> = SKELETON
            .iter()
            .filter(|&&(a, b)| visible(&canonical[a]) && visible(&canonical[b]))
            .flat_map(|&(a, b)| [a, b])
            .map(|j| Point2 { x: f64::from(canonical[j].x), y: f64::from(canonical[j].y) })
            .collect();
        if !bones.is_empty() {
            out.points.push(PointsAnnotation {
                timestamp: t,
                points_type: POINTS_LINE_LIST,
                points: bones,
                outline_color: Color::BONE,
                outline_colors: Vec::new(),
                fill_color: Color::CLEAR,
                thickness: 2.0,
            });
        }
    }
    if bbox.iter().all(|v| v.is_finite()) {
        out.texts.push(TextAnnotation {
            timestamp: t,
            position: Point2 { x: f64::from(bbox[0]), y: f64::from(bbox[1]) },
            text: label,
            font_size: 14.0,
            text_color: Color::WHITE,
            background_color: Color::LABEL_BACKGROUND,
        });
    }
}

/// A tracked diver's 2D keypoints.
pub fn tracked_annotations(p: &TrackedPose2d) -> ImageAnnotations {
    let mut out = ImageAnnotations { circles: Vec::new(), points: Vec::new(), texts: Vec::new() };
    let label = format!("diver {} ({:.2})", p.track_id, p.score);
    annotate(&mut out, Time::from_ns(p.header.capture_ns), &p.layout, p.bbox, &p.keypoints, label);
    out
}

/// Every person the detector found in one frame.
pub fn detection_annotations(d: &Detections2d) -> ImageAnnotations {
    let mut out = ImageAnnotations { circles: Vec::new(), points: Vec::new(), texts: Vec::new() };
    let t = Time::from_ns(d.header.capture_ns);
    for det in &d.detections {
        annotate(&mut out, t, &d.layout, det.bbox, &det.keypoints, format!("{:.2}", det.score));
    }
    out
}

/// The image bytes a camera frame message may carry: `"image": {"format": "jpeg", "data":
/// "<base64>"}` beside the frame's fields.
#[derive(Debug, Clone, Deserialize)]
struct FrameImage {
    header: diverwatch_proto::Header,
    camera: String,
    image: ImageBytes,
}

#[derive(Debug, Clone, Deserialize)]
struct ImageBytes {
    format: String,
    data: String,
}

const IMAGE_FORMATS: [&str; 4] = ["jpeg", "png", "webp", "avif"];

/// A camera frame that carries an image of a format Foxglove decodes.
pub fn compressed_image(frame_json: &[u8]) -> Option<CompressedImage> {
    let f: FrameImage = serde_json::from_slice(frame_json).ok()?;
    let format = f.image.format.to_ascii_lowercase();
    if !IMAGE_FORMATS.contains(&format.as_str()) || f.image.data.is_empty() {
        return None;
    }
    Some(CompressedImage { timestamp: Time::from_ns(f.header.capture_ns), frame_id: f.camera, data: f.image.data, format })
}

fn encode<T: Serialize>(kind: DisplayKind, msg: &T) -> Option<Display> {
    serde_json::to_vec(msg).ok().map(|json| Display { kind, json })
}

/// The display message of a message on `key`, if its topic has one and the payload decodes.
pub fn display(key: &KeyExpr, payload: &[u8]) -> Option<Display> {
    match key.topic {
        Topic::Pose3d { .. } | Topic::TruthPose3d { .. } => {
            let p: Pose3d = serde_json::from_slice(payload).ok()?;
            encode(DisplayKind::SceneUpdate, &scene_update(&p))
        }
        Topic::Pose2d { .. } => {
            let p: TrackedPose2d = serde_json::from_slice(payload).ok()?;
            encode(DisplayKind::ImageAnnotations, &tracked_annotations(&p))
        }
        Topic::Detections { .. } => {
            let d: Detections2d = serde_json::from_slice(payload).ok()?;
            encode(DisplayKind::ImageAnnotations, &detection_annotations(&d))
        }
        Topic::Frame { .. } => encode(DisplayKind::CompressedImage, &compressed_image(payload)?),
        _ => None,
    }
}

#[cfg(test)]
mod tests;
