//! A lifter applied to whole recordings: what `lift run` writes, and what `eval --lifter`,
//! `eval --sweep --lifter` and `dataset --lifter` feed the classifier instead of the
//! simulator's observation model.

use crate::arg_groups::{TimebaseArgs, VariantArg, load_lifter};
use anyhow::{Context, Result, bail};
use diverwatch_pipeline::lift::{LiftStage, Lifted, lifted_msg};
use diverwatch_pipeline::{KeyedStamper, StageError};
use diverwatch_proto::{CameraInfo, KeyExpr, RECORDING_METADATA, Topic, TrackedPose2d};
use diverwatch_recording::{RecordingReader, RecordingWriter};
use std::path::{Path, PathBuf};

/// A lifter applied to whole simulated recordings: what `eval --lifter`, `eval --sweep --lifter`
/// and `dataset --lifter` feed the classifier instead of the simulator's observation model.
pub struct RecordingLifter {
    stage: LiftStage,
    name: String,
}

impl RecordingLifter {
    /// Loads the lifter of `--lifter` (a model directory or ONNX file).
    pub fn open(lifter: &Path, timebase: &TimebaseArgs) -> Result<Self> {
        let stage = LiftStage::new(load_lifter("--lifter", lifter, &VariantArg { variant: None })?, timebase.config()?)
            .with_swap_guard(timebase.swap.config())
            .with_edge_padding(timebase.edge_padding());
        Ok(RecordingLifter { stage, name: lifter.display().to_string() })
    }

    /// Which lifter this is, for datasets and classifier cards.
    pub fn identity(&self) -> diverwatch_proto::LifterIdentity {
        self.stage.identity(&self.name)
    }

    /// Writes `input` with lifted poses to `output` (see [`lift_recording`]) and returns `output`.
    pub fn lift(&mut self, input: &Path, output: PathBuf) -> Result<PathBuf> {
        lift_recording(&mut self.stage, &self.name, input, &output)?;
        Ok(output)
    }
}

/// Copies `input` to `output` with its `.../pose3d` channels replaced by the stage's poses of
/// its `.../pose2d` tracks (what `lift run` and `eval --lifter` do); (lifted, skipped).
pub fn lift_recording(stage: &mut LiftStage, model_name: &str, input: &Path, output: &Path) -> Result<(u64, u64)> {
    stage.clear();
    let reader = RecordingReader::open(input).with_context(|| format!("--in {}", input.display()))?;
    let meta = reader.metadata(RECORDING_METADATA)?;
    let synthetic = meta.as_ref().is_some_and(|m| m.get("synthetic").is_some_and(|v| v == "true"));
    let mut w = RecordingWriter::create(output, synthetic).with_context(|| format!("--out {}", output.display()))?;
    let mut stamp = KeyedStamper::default();
    let (mut lifted, mut skipped) = (0u64, 0u64);
    for m in reader.messages()? {
        let m = m?;
        let Some(key) = KeyExpr::parse(&m.topic) else { continue };
        if matches!(key.topic, Topic::Pose3d { .. }) {
            continue;
        }
        let value: serde_json::Value = serde_json::from_slice(&m.data).with_context(|| format!("{}: message on {} is not JSON", input.display(), m.topic))?;
        w.write_key(&key, m.log_ns as i64, &value)?;
        match &key.topic {
            Topic::CameraInfo { camera } => {
                if let Ok(info) = reader.decode::<CameraInfo>(&m) {
                    stage.on_camera_info(&key.robot, camera, &info);
                }
            }
            Topic::Pose2d { track } => {
                let Ok(p) = reader.decode::<TrackedPose2d>(&m) else {
                    skipped += 1;
                    continue;
                };
                let done = match stage.on_pose2d(&key.robot, *track, &p) {
                    Ok(done) => done,
                    Err(StageError::Lift { reason, .. }) => bail!("{}: {reason}", input.display()),
                    Err(_) => {
                        skipped += 1;
                        continue;
                    }
                };
                for Lifted { clip: c, pose } in done {
                    let out_key = KeyExpr::new(key.robot.clone(), Topic::Pose3d { track: *track });
                    let header = stamp.header(&out_key, c.t_ns);
                    w.write_key(&out_key, c.t_ns, &lifted_msg(header, *track, &pose, &c))?;
                    lifted += 1;
                }
            }
            _ => {}
        }
    }
    if let Some(mut meta) = meta {
        meta.insert("lifter".into(), model_name.to_string());
        meta.insert("lifter.variant".into(), stage.lifter().variant().name().into());
        w.write_metadata(RECORDING_METADATA, meta)?;
    }
    w.finish()?;
    Ok((lifted, skipped))
}
