//! `diverwatch plot`: one diver's pseudo-IMU and label over time, as a PNG.

use crate::recorded_windows::PoseChoice;
use crate::shared::register_font;
use anyhow::{Result, anyhow, bail};
use clap::Args;
use diverwatch_core::imu::FeatureLayout;
use diverwatch_core::window::{WindowBuilder, WindowConfig, WindowEvent};
use diverwatch_pipeline::features::observation;
use diverwatch_proto::{GroundTruthLabel, KeyExpr, Pose3d, Topic};
use diverwatch_recording::RecordingReader;
use plotters::prelude::*;
use std::path::{Path, PathBuf};

#[derive(Debug, Clone, Args)]
pub struct PlotArgs {
    /// A recording (e.g. from `diverwatch simulate`).
    #[arg(long = "in")]
    pub input: PathBuf,
    /// Diver track to plot.
    #[arg(long, default_value_t = 0)]
    pub track: u32,
    /// Which 3D poses to use.
    #[arg(long, value_enum, default_value_t = PoseChoice::Observed)]
    pub source: PoseChoice,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
}

struct Series {
    /// Index into `t` where each uninterrupted run starts (the time base reset before it).
    runs: Vec<usize>,
    t: Vec<f64>,
    /// |a| of left wrist, right wrist, left ankle, right ankle, m/s^2.
    limbs: [Vec<f64>; 4],
    /// |alpha| of the body frame, rad/s^2.
    rot: Vec<f64>,
    labels: Vec<(f64, f64)>,
}

fn series(args: &PlotArgs) -> Result<Series> {
    let reader = RecordingReader::open(&args.input)?;
    // One-step windows: the per-step pseudo-IMU from the same builder the pipeline uses.
    let cfg = WindowConfig { layout: FeatureLayout::Both, n: 1, stride: 1, ..WindowConfig::default() };
    let mut builder = WindowBuilder::new(cfg)?;
    let mut s = Series { runs: vec![0], t: vec![], limbs: Default::default(), rot: vec![], labels: vec![] };
    let mut t0: Option<i64> = None;
    let secs = |t0: i64, t: i64| (t - t0) as f64 * 1e-9;
    for m in reader.messages()? {
        let m = m?;
        let Some(key) = KeyExpr::parse(&m.topic) else { continue };
        match key.topic {
            Topic::Label { track } if track == args.track => {
                let l: GroundTruthLabel = reader.decode(&m)?;
                let t0 = *t0.get_or_insert(l.header.capture_ns);
                s.labels.push((secs(t0, l.header.capture_ns), f64::from(l.swimming)));
            }
            Topic::Pose3d { track } | Topic::TruthPose3d { track } if track == args.track => {
                let truth = matches!(key.topic, Topic::TruthPose3d { .. });
                if truth != (args.source == PoseChoice::Truth) {
                    continue;
                }
                let p: Pose3d = reader.decode(&m)?;
                let Some(obs) = observation(&p) else { continue };
                let t0 = *t0.get_or_insert(obs.t_ns);
                for ev in builder.push(&obs) {
                    if let WindowEvent::Reset { .. } = ev
                        && s.runs.last() != Some(&s.t.len())
                    {
                        s.runs.push(s.t.len());
                    }
                    if let WindowEvent::Window(w) = ev {
                        let mag = |c: usize| (w.data[c] as f64).hypot(w.data[c + 1] as f64).hypot(w.data[c + 2] as f64);
                        // Channels: joints 0..5 then 7..11 (root dropped), 3 each; rot at 33.
                        let idx = [4 * 3, 5 * 3, 9 * 3, 10 * 3];
                        s.t.push(secs(t0, w.end_ns));
                        for (k, &c) in idx.iter().enumerate() {
                            s.limbs[k].push(mag(c));
                        }
                        s.rot.push(mag(33));
                    }
                }
            }
            _ => {}
        }
    }
    if s.t.is_empty() {
        bail!("{}: no poses for diver {} to plot", args.input.display(), args.track);
    }
    Ok(s)
}

/// Draws diver `track` of the recording `input` from its `source` poses into the PNG `out`
/// (what `demo` draws of its dive).
pub fn plot_diver(input: &Path, track: u32, source: PoseChoice, out: &Path) -> Result<()> {
    run(PlotArgs { input: input.to_path_buf(), track, source, out: out.to_path_buf() })
}

pub fn run(args: PlotArgs) -> Result<()> {
    register_font()?;
    let s = series(&args)?;
    draw(&args, &s).map_err(|e| anyhow!("cannot draw {}: {e}", args.out.display()))?;
    println!("wrote {}", args.out.display());
    Ok(())
}

fn draw(args: &PlotArgs, s: &Series) -> std::result::Result<(), Box<dyn std::error::Error>> {
    let root = BitMapBackend::new(&args.out, (1400, 900)).into_drawing_area();
    root.fill(&WHITE)?;
    let root = root.titled(
        &format!(
            "Simulated dive (SYNTHETIC): diver {}, pseudo-IMU from {} 3D poses",
            args.track,
            match args.source {
                PoseChoice::Observed => "observed",
                PoseChoice::Truth => "ground-truth",
            }
        ),
        ("sans-serif", 24),
    )?;
    let areas = root.split_by_breakpoints([] as [i32; 0], [430, 720]);
    let t_max = s.t.last().copied().unwrap_or(1.0).max(s.labels.last().map_or(0.0, |l| l.0));
    // One line per uninterrupted run: nothing is drawn across a reset.
    let runs: Vec<std::ops::Range<usize>> = s.runs.iter().zip(s.runs.iter().skip(1).chain([&s.t.len()])).map(|(&a, &b)| a..b).collect();
    let p99 = |v: &[f64]| {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        v.get(v.len() * 99 / 100).copied().unwrap_or(1.0).max(1e-3)
    };
    let limb_max = s.limbs.iter().map(|l| p99(l)).fold(0.0, f64::max) * 1.2;
    let mut c = ChartBuilder::on(&areas[0])
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(70)
        .caption("translational acceleration, hip-relative |a| (m/s^2)", ("sans-serif", 18))
        .build_cartesian_2d(0.0..t_max, 0.0..limb_max)?;
    c.configure_mesh().x_desc("time (s)").draw()?;
    let names = ["left wrist", "right wrist", "left ankle", "right ankle"];
    let colors = [RED, BLUE, GREEN, MAGENTA];
    for k in 0..4 {
        let color = colors[k];
        for (i, r) in runs.iter().enumerate() {
            let line = LineSeries::new(s.t[r.clone()].iter().copied().zip(s.limbs[k][r.clone()].iter().copied()), color.stroke_width(1));
            let drawn = c.draw_series(line)?;
            if i == 0 {
                drawn.label(names[k]).legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], color));
            }
        }
    }
    c.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw()?;

    let mut c = ChartBuilder::on(&areas[1])
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(70)
        .caption("rotational acceleration of the body frame |alpha| (rad/s^2)", ("sans-serif", 18))
        .build_cartesian_2d(0.0..t_max, 0.0..p99(&s.rot) * 1.2)?;
    c.configure_mesh().x_desc("time (s)").draw()?;
    for r in &runs {
        c.draw_series(LineSeries::new(s.t[r.clone()].iter().copied().zip(s.rot[r.clone()].iter().copied()), BLACK.stroke_width(1)))?;
    }

    let mut c = ChartBuilder::on(&areas[2])
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .caption("ground-truth label: 1 swimming, 0 not swimming", ("sans-serif", 18))
        .build_cartesian_2d(0.0..t_max, -0.1..1.1)?;
    c.configure_mesh().x_desc("time (s)").y_labels(3).draw()?;
    c.draw_series(LineSeries::new(s.labels.iter().copied(), RGBColor(200, 120, 0).stroke_width(3)))?;
    root.present()?;
    Ok(())
}
