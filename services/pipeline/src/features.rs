//! The features stage: 3D poses -> one window builder per (robot, track) -> `ImuWindow`s.

use crate::stage::{Output, Stage, StageError, Stamper};
use diverwatch_core::layout::JOINTS;
use diverwatch_core::timebase::Observation;
use diverwatch_core::window::{WindowBuilder, WindowConfig, WindowEvent};
use diverwatch_proto::{FeatureLayout, ImuWindow, KeyExpr, Pose3d, Topic};
use std::collections::BTreeMap;
use std::collections::btree_map::Entry;

/// Converts a pose message to a time-base observation; `None` for a malformed one.
pub fn observation(p: &Pose3d) -> Option<Observation<3>> {
    if p.joints.len() != JOINTS || p.confidence.len() != JOINTS {
        return None;
    }
    Some(Observation {
        t_ns: p.header.capture_ns,
        points: std::array::from_fn(|j| p.joints[j]),
        confidence: std::array::from_fn(|j| p.confidence[j]),
    })
}

pub struct FeaturesStage {
    cfg: WindowConfig,
    builders: BTreeMap<(String, u32), WindowBuilder>,
    stamp: Stamper,
}

impl FeaturesStage {
    pub fn new(layout: FeatureLayout, n: usize) -> Result<Self, StageError> {
        let cfg = WindowConfig { layout, n, stride: 1, ..WindowConfig::default() };
        cfg.validate().map_err(|e| StageError::Config(format!("window length: {e}")))?;
        Ok(FeaturesStage { cfg, builders: BTreeMap::new(), stamp: Stamper::default() })
    }

    pub fn config(&self) -> &WindowConfig {
        &self.cfg
    }
}

impl Stage for FeaturesStage {
    type Input = Pose3d;

    fn name(&self) -> &'static str {
        "features"
    }

    /// A pose arrived on `key`: the windows it completes (none until N + 2 poses without a gap).
    fn on_input(&mut self, key: &KeyExpr, pose: &Pose3d, out: &mut Vec<Output>) -> Result<(), StageError> {
        let Topic::Pose3d { track } = key.topic else { return Err(StageError::WrongKey(key.to_string())) };
        let obs = observation(pose).ok_or_else(|| StageError::MalformedPose(key.to_string()))?;
        let b = match self.builders.entry((key.robot.clone(), track)) {
            Entry::Occupied(e) => e.into_mut(),
            // The configuration was validated in `new`, so this cannot fail; refuse rather than panic.
            Entry::Vacant(e) => e.insert(
                WindowBuilder::new(self.cfg).map_err(|err| StageError::Window { key: key.to_string(), reason: err.to_string() })?,
            ),
        };
        for ev in b.push(&obs) {
            let WindowEvent::Window(w) = ev else { continue };
            let msg = ImuWindow {
                header: self.stamp.header(&key.robot, w.newest_ns),
                track_id: track,
                layout: self.cfg.layout,
                n: self.cfg.n,
                dt: self.cfg.dt_s(),
                start_ns: w.start_ns,
                end_ns: w.end_ns,
                data: w.data,
            };
            out.push(Output::Imu(KeyExpr::new(key.robot.clone(), Topic::Imu { track }), msg));
        }
        Ok(())
    }
}
