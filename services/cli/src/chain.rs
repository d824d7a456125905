//! The downstream chain run over a recording in one process, with no transport: observed 3D
//! poses -> time base and pseudo-IMU windows -> classifier -> consistency check and diver state.
//! The same core types the services will run; the demo and `diverwatch score-dive` use it.

use crate::features::observation;
use crate::zoo::LoadedModel;
use anyhow::Result;
use diverwatch_core::monitor::{DiverMonitor, MonitorConfig, MonitorEvent};
use diverwatch_core::window::{WindowBuilder, WindowConfig, WindowEvent};
use diverwatch_proto::{KeyExpr, Pose3d, Topic};
use diverwatch_recording::RecordingReader;
use std::collections::BTreeMap;

/// Something the chain decided about one diver.
#[derive(Debug, Clone, PartialEq)]
pub struct ChainEvent {
    pub track_id: u32,
    pub event: MonitorEvent,
}

/// What the chain saw.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ChainSummary {
    pub events: Vec<ChainEvent>,
    /// (track, window end ns, p(swimming)) of every prediction.
    pub predictions: Vec<(u32, i64, f32)>,
    pub malformed: u64,
}

struct Diver {
    windows: WindowBuilder,
    monitor: DiverMonitor,
}

/// Runs every diver of `reader` through windows (stride 1), `model` and the monitor.
pub fn run(reader: &RecordingReader, model: &mut LoadedModel, monitor: MonitorConfig) -> Result<ChainSummary> {
    let window_cfg = WindowConfig { layout: model.card.layout, n: model.card.n, stride: 1, ..WindowConfig::default() };
    let mut divers: BTreeMap<u32, Diver> = BTreeMap::new();
    let mut out = ChainSummary::default();
    for m in reader.messages()? {
        let m = m?;
        let Some(key) = KeyExpr::parse(&m.topic) else { continue };
        match key.topic {
            Topic::Frame { .. } => {
                // Frames keep time going for divers who are not seen.
                let Ok(meta) = reader.decode::<diverwatch_proto::FrameMeta>(&m) else {
                    out.malformed += 1;
                    continue;
                };
                for (&track_id, d) in divers.iter_mut() {
                    for event in d.monitor.on_tick(meta.header.capture_ns) {
                        out.events.push(ChainEvent { track_id, event });
                    }
                }
            }
            Topic::Pose3d { track } => {
                let Some(obs) = reader.decode::<Pose3d>(&m).ok().as_ref().and_then(observation) else {
                    out.malformed += 1;
                    continue;
                };
                if !divers.contains_key(&track) {
                    divers.insert(track, Diver { windows: WindowBuilder::new(window_cfg)?, monitor: DiverMonitor::new(monitor)? });
                }
                let Some(d) = divers.get_mut(&track) else { continue };
                let mut events = d.monitor.on_seen(obs.t_ns);
                for ev in d.windows.push(&obs) {
                    if let WindowEvent::Window(w) = ev {
                        let p = model.predict_raw(&w.data)?;
                        out.predictions.push((track, w.newest_ns, p[1]));
                        events.extend(d.monitor.on_prediction(w.newest_ns, diverwatch_models::label_of(&p)));
                    }
                }
                out.events.extend(events.into_iter().map(|event| ChainEvent { track_id: track, event }));
            }
            _ => {}
        }
    }
    Ok(out)
}
