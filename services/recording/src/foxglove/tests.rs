#![allow(clippy::unwrap_used)] // tests
use super::*;
use diverwatch_proto::{Detection2d, Header};
use serde_json::Value;

fn header(capture_ns: i64) -> Header {
    Header { robot: "auv1".into(), seq: 0, capture_ns }
}

fn pose3d(source: PoseSource) -> Pose3d {
    Pose3d {
        header: header(12_345_678_901),
        track_id: 3,
        source,
        frame: PoseFrame::Camera,
        joints: (0..12).map(|i| [i as f64 * 0.1, 0.2, 3.0]).collect(),
        confidence: vec![0.9; 12],
        delay_ns: 0,
    }
}

/// Checks that `v` has only fields the schema declares, of the declared JSON types, with every
/// required field present. Enough JSON Schema for what schemars generates for plain structs.
fn conforms(schema: &Value, v: &Value, at: &str) -> Result<(), String> {
    if schema == &Value::Bool(true) {
        return Ok(());
    }
    let types: Vec<&str> = match &schema["type"] {
        Value::String(t) => vec![t.as_str()],
        Value::Array(ts) => ts.iter().filter_map(Value::as_str).collect(),
        _ => return Err(format!("{at}: schema without a type: {schema}")),
    };
    let ok = types.iter().any(|t| match *t {
        "object" => v.is_object(),
        "array" => v.is_array(),
        "number" => v.is_number(),
        "integer" => v.is_i64() || v.is_u64(),
        "string" => v.is_string(),
        "boolean" => v.is_boolean(),
        "null" => v.is_null(),
        _ => false,
    });
    if !ok {
        return Err(format!("{at}: {v} is not of type {types:?}"));
    }
    if let Some(obj) = v.as_object() {
        let props = schema["properties"].as_object().ok_or_else(|| format!("{at}: object schema without properties"))?;
        for (k, val) in obj {
            let s = props.get(k).ok_or_else(|| format!("{at}: field `{k}` is not in the schema"))?;
            conforms(s, val, &format!("{at}.{k}"))?;
        }
        for r in schema["required"].as_array().into_iter().flatten().filter_map(Value::as_str) {
            if !obj.contains_key(r) {
                return Err(format!("{at}: required field `{r}` missing"));
            }
        }
    }
    if let Some(items) = v.as_array() {
        for (i, item) in items.iter().enumerate() {
            conforms(&schema["items"], item, &format!("{at}[{i}]"))?;
        }
    }
    Ok(())
}

fn schema(kind: DisplayKind) -> Value {
    serde_json::from_str(kind.schema()).unwrap()
}

fn fields(schema: &Value) -> Vec<String> {
    let mut f: Vec<String> = schema["properties"].as_object().unwrap().keys().cloned().collect();
    f.sort();
    f
}

fn sorted(names: &[&str]) -> Vec<String> {
    let mut f: Vec<String> = names.iter().map(|s| s.to_string()).collect();
    f.sort();
    f
}

/// The field names of Foxglove's schema definitions (docs.foxglove.dev message schemas), for
/// every type these channels write.
#[test]
fn schemas_have_exactly_the_fields_of_foxgloves_definitions() {
    let time = ["sec", "nsec"];
    let color = ["r", "g", "b", "a"];
    let pose = ["position", "orientation"];
    let scene = schema(DisplayKind::SceneUpdate);
    assert_eq!(scene["title"], "foxglove.SceneUpdate");
    assert_eq!(fields(&scene), sorted(&["deletions", "entities"]));
    let deletion = &scene["properties"]["deletions"]["items"];
    assert_eq!(fields(deletion), sorted(&["timestamp", "type", "id"]));
    let entity = &scene["properties"]["entities"]["items"];
    assert_eq!(
        fields(entity),
        sorted(&[
            "timestamp",
            "frame_id",
            "id",
            "lifetime",
            "frame_locked",
            "metadata",
            "arrows",
            "cubes",
            "spheres",
            "cylinders",
            "lines",
            "triangles",
            "texts",
            "models"
        ])
    );
    assert_eq!(fields(&entity["properties"]["timestamp"]), sorted(&time));
    assert_eq!(fields(&entity["properties"]["lifetime"]), sorted(&time));
    assert_eq!(fields(&entity["properties"]["metadata"]["items"]), sorted(&["key", "value"]));
    let sphere = &entity["properties"]["spheres"]["items"];
    assert_eq!(fields(sphere), sorted(&["pose", "size", "color"]));
    assert_eq!(fields(&sphere["properties"]["pose"]), sorted(&pose));
    assert_eq!(fields(&sphere["properties"]["pose"]["properties"]["orientation"]), sorted(&["x", "y", "z", "w"]));
    assert_eq!(fields(&sphere["properties"]["color"]), sorted(&color));
    let line = &entity["properties"]["lines"]["items"];
    assert_eq!(fields(line), sorted(&["type", "pose", "thickness", "scale_invariant", "points", "color", "colors", "indices"]));
    assert_eq!(fields(&line["properties"]["points"]["items"]), sorted(&["x", "y", "z"]));

    let ann = schema(DisplayKind::ImageAnnotations);
    assert_eq!(ann["title"], "foxglove.ImageAnnotations");
    assert_eq!(fields(&ann), sorted(&["circles", "points", "texts"]));
    let circle = &ann["properties"]["circles"]["items"];
    assert_eq!(fields(circle), sorted(&["timestamp", "position", "diameter", "thickness", "fill_color", "outline_color"]));
    let points = &ann["properties"]["points"]["items"];
    assert_eq!(fields(points), sorted(&["timestamp", "type", "points", "outline_color", "outline_colors", "fill_color", "thickness"]));
    assert_eq!(fields(&points["properties"]["points"]["items"]), sorted(&["x", "y"]));
    let text = &ann["properties"]["texts"]["items"];
    assert_eq!(fields(text), sorted(&["timestamp", "position", "text", "font_size", "text_color", "background_color"]));

    let img = schema(DisplayKind::CompressedImage);
    assert_eq!(img["title"], "foxglove.CompressedImage");
    assert_eq!(fields(&img), sorted(&["timestamp", "frame_id", "data", "format"]));
    assert_eq!(img["properties"]["data"]["contentEncoding"], "base64");
    // Inlined, as Foxglove's own JSON schemas are: no references to resolve.
    for kind in DisplayKind::ALL {
        assert!(!kind.schema().contains("$ref"), "{} has a $ref", kind.schema_name());
    }
}

/// The schemas shipped in `services/recording/schemas/` are the ones the recorder writes.
/// `DIVERWATCH_BLESS=1 cargo test -p diverwatch-recording` rewrites them.
#[test]
fn shipped_schema_files_match_the_generated_schemas() {
    let dir = std::path::Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR")).join("schemas");
    for kind in DisplayKind::ALL {
        let path = dir.join(format!("{}.json", kind.schema_name()));
        let want = format!("{}\n", kind.schema());
        if std::env::var_os("DIVERWATCH_BLESS").is_some() {
            std::fs::write(&path, &want).unwrap();
        }
        let got = std::fs::read_to_string(&path).unwrap_or_default();
        assert_eq!(got, want, "{} is stale: rerun with DIVERWATCH_BLESS=1", path.display());
    }
}

#[test]
fn a_3d_pose_becomes_joint_spheres_and_bone_lines_that_conform() {
    let mut p = pose3d(PoseSource::Lifted);
    // Right wrist (5) lost: its sphere and the right forearm (3-5) go.
    p.joints[5] = [f64::NAN, 0.0, 0.0];
    let s = scene_update(&p);
    let e = &s.entities[0];
    assert_eq!((e.id.as_str(), e.frame_id.as_str()), ("diver/3", "camera"));
    assert_eq!(e.timestamp, Time { sec: 12, nsec: 345_678_901 });
    assert_eq!(e.spheres.len(), 11);
    assert_eq!(e.spheres[0].pose.position, Vector3 { x: 0.0, y: 0.2, z: 3.0 });
    assert_eq!(e.lines.len(), 1);
    assert_eq!(e.lines[0].line_type, LINE_LIST);
    assert_eq!(e.lines[0].points.len(), 2 * (SKELETON.len() - 1));
    let v = serde_json::to_value(&s).unwrap();
    conforms(&schema(DisplayKind::SceneUpdate), &v, "SceneUpdate").unwrap();
    // The check can fail: a misspelt field is caught.
    let mut bad = v.clone();
    bad["entities"][0]["spheres"][0]["colour"] = bad["entities"][0]["spheres"][0]["color"].clone();
    assert!(conforms(&schema(DisplayKind::SceneUpdate), &bad, "SceneUpdate").unwrap_err().contains("colour"));
    // Ground truth is its own entity, so both can be shown together.
    assert_eq!(scene_update(&pose3d(PoseSource::Truth)).entities[0].id, "diver/3/truth");
}

#[test]
fn skeleton_bones_join_the_twelve_canonical_joints_into_one_body() {
    let mut seen = [false; 12];
    for &(a, b) in &SKELETON {
        assert!(a < 12 && b < 12 && a != b);
        seen[a] = true;
        seen[b] = true;
    }
    assert!(seen.iter().all(|&s| s), "a joint without a bone");
    // Connected: 12 joints, 12 edges, every joint reachable from the left shoulder.
    let mut reach = vec![0usize];
    let mut i = 0;
    while i < reach.len() {
        for &(a, b) in &SKELETON {
            for (x, y) in [(a, b), (b, a)] {
                if x == reach[i] && !reach.contains(&y) {
                    reach.push(y);
                }
            }
        }
        i += 1;
    }
    assert_eq!(reach.len(), 12);
}

#[test]
fn keypoints_become_points_coloured_by_confidence_bones_and_a_label() {
    // COCO-17: face points (0..5) and the body; the left knee (canonical 8 = COCO 13) unseen.
    let keypoints: Vec<Keypoint2d> = (0..17).map(|i| Keypoint2d { x: 100.0 + i as f32, y: 200.0, confidence: if i == 13 { 0.0 } else { 0.5 } }).collect();
    let p = TrackedPose2d {
        header: header(2_000_000_000),
        camera: "front".into(),
        track_id: 1,
        layout: "coco17".into(),
        bbox: [10.0, 20.0, 300.0, 400.0],
        score: 0.87,
        keypoints: keypoints.clone(),
    };
    let a = tracked_annotations(&p);
    assert_eq!(a.points.len(), 2);
    assert_eq!((a.points[0].points_type, a.points[0].points.len(), a.points[0].outline_colors.len()), (POINTS, 16, 16));
    assert_eq!(a.points[0].outline_colors[0], Color::confidence(0.5));
    // Bones touching the left knee (6-8, 8-10) are not drawn.
    assert_eq!((a.points[1].points_type, a.points[1].points.len()), (POINTS_LINE_LIST, 2 * (SKELETON.len() - 2)));
    assert_eq!(a.texts[0].text, "diver 1 (0.87)");
    assert_eq!(a.texts[0].position, Point2 { x: 10.0, y: 20.0 });
    conforms(&schema(DisplayKind::ImageAnnotations), &serde_json::to_value(&a).unwrap(), "ImageAnnotations").unwrap();

    let d = Detections2d {
        header: header(0),
        camera: "front".into(),
        layout: "coco17".into(),
        detections: vec![Detection2d { bbox: [0.0; 4], score: 0.5, keypoints: keypoints.clone() }, Detection2d { bbox: [1.0; 4], score: 0.4, keypoints }],
    };
    let a = detection_annotations(&d);
    assert_eq!((a.points.len(), a.texts.len()), (4, 2));
    conforms(&schema(DisplayKind::ImageAnnotations), &serde_json::to_value(&a).unwrap(), "ImageAnnotations").unwrap();
    // An unknown layout still shows the points, without bones.
    let odd = TrackedPose2d { layout: "mystery".into(), ..p };
    assert_eq!(tracked_annotations(&odd).points.len(), 1);
}

#[test]
fn frames_become_compressed_images_only_when_they_carry_an_image() {
    let meta = serde_json::json!({
        "header": {"robot": "auv1", "seq": 4, "capture_ns": 1_500_000_000i64},
        "camera": "front", "width": 2, "height": 2, "frame_index": 4
    });
    let key = KeyExpr::new("auv1", Topic::Frame { camera: "front".into() });
    assert_eq!(display(&key, &serde_json::to_vec(&meta).unwrap()), None);
    let mut with = meta.clone();
    with["image"] = serde_json::json!({"format": "JPEG", "data": "/9j/4AAQSkZJRg=="});
    let d = display(&key, &serde_json::to_vec(&with).unwrap()).unwrap();
    assert_eq!(d.kind, DisplayKind::CompressedImage);
    let v: Value = serde_json::from_slice(&d.json).unwrap();
    assert_eq!(v["format"], "jpeg");
    assert_eq!(v["frame_id"], "front");
    assert_eq!(v["timestamp"], serde_json::json!({"sec": 1, "nsec": 500_000_000}));
    conforms(&schema(DisplayKind::CompressedImage), &v, "CompressedImage").unwrap();
    with["image"]["format"] = "bmp".into();
    assert_eq!(display(&key, &serde_json::to_vec(&with).unwrap()), None);
}

#[test]
fn other_topics_and_garbage_have_no_display() {
    let k = KeyExpr::new("auv1", Topic::Pose3d { track: 0 });
    assert_eq!(display(&k, b"not json"), None);
    assert_eq!(display(&KeyExpr::new("auv1", Topic::Alert), b"{}"), None);
    let d = display(&k, &serde_json::to_vec(&pose3d(PoseSource::SimulatedObservation)).unwrap()).unwrap();
    assert_eq!(d.kind, DisplayKind::SceneUpdate);
    assert_eq!(display_topic(&k.to_string()), "diverwatch/auv1/diver/0/pose3d/foxglove");
}

#[test]
fn times_split_into_seconds_and_nanoseconds() {
    assert_eq!(Time::from_ns(-5), Time { sec: 0, nsec: 0 });
    assert_eq!(Time::from_ns(1_000_000_001), Time { sec: 1, nsec: 1 });
    assert_eq!(Duration::from_ns(-1), Duration { sec: -1, nsec: 999_999_999 });
}
