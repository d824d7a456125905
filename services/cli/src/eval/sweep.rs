//! `diverwatch eval --sweep DIR`: the operating curve (issue 13, item 6). Each decision rule
//! over a range of thresholds on the SAME simulated dives (synthetic): stop -> alert delay
//! (median, p95), missed stops and false alarms per diver-hour, as `DIR/operating-curve.json`
//! and `DIR/operating-curve.png`.
//!
//! Each dive is simulated once and, per path, lifted and classified once (the expensive part);
//! what the chain hands its monitor stage (sightings, predictions, ticks, camera frames) is kept
//! and replayed through a fresh `MonitorStage` per setting. The rule only ever sees those calls,
//! so this is the same as a full replay per setting; every run checks it on the paper's default
//! setting against the full chain's own decisions.

mod plot;

use super::score::{DelayFigures, score_dive, truth};
use super::{EvalArgs, EvalReport, ROBOT, SweepArgs, SweepPath, dive_set};
use crate::lifted_recording::RecordingLifter;
use crate::replay::{ReplayOutcome, recorded_inputs};
use crate::shared::{monitor_config, secs};
use crate::simulate::write_dive;
use crate::zoo::load_model;
use anyhow::{Context, Result, anyhow, bail};
use diverwatch_core::monitor::{ConsistencyConfig, DecisionRule, MonitorConfig};
use diverwatch_models::LoadedModel;
use diverwatch_pipeline::{Chain, Decision, Driver, Input, MonitorStage, Output, Pacing, Stage, Step};
use diverwatch_proto::{KeyExpr, Pose3d, Prediction, TrackedPose2d};
use diverwatch_recording::RecordingReader;
use indicatif::{ProgressBar, ProgressStyle};
use plotters::style::RGBColor;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// Size of `operating-curve.png`, pixels (2 x 2 panels: every stop above, the stops in view below).
pub const PLOT_SIZE: (u32, u32) = (1600, 1360);

/// The goals of issue 13 (the shaded region of the plot).
const GOAL_FA_PER_HOUR: f64 = 0.1;
const GOAL_MEDIAN_S: f64 = 4.0;
const GOAL_P95_S: f64 = 7.0;

/// The paper's delta (G = 2 delta + 1 = 15): always on the delta curve, the marked point.
const PAPER_DELTA: usize = 7;

/// Which threshold a curve moves.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Knob {
    Delta,
    VoteInterval,
    Budget,
}

impl Knob {
    const ALL: [Knob; 3] = [Knob::Delta, Knob::VoteInterval, Knob::Budget];

    fn rule(self) -> &'static str {
        match self {
            Knob::Delta | Knob::VoteInterval => "paper",
            Knob::Budget => "evidence",
        }
    }

    fn name(self) -> &'static str {
        match self {
            Knob::Delta => "delta",
            Knob::VoteInterval => "vote_interval_s",
            Knob::Budget => "false_alarms_per_hour",
        }
    }

    fn description(self) -> &'static str {
        match self {
            Knob::Delta => "paper's consistency check, G = 2 delta + 1, every prediction votes",
            Knob::VoteInterval => "paper's consistency check, G = 15, delta = 7, one majority vote per interval",
            Knob::Budget => "evidence rule (CUSUM of LLRs), stop threshold ln(samples per hour / budget)",
        }
    }

    /// The legend's name of the curve.
    fn legend(self) -> &'static str {
        match self {
            Knob::Delta => "paper, delta (G = 2 delta + 1)",
            Knob::VoteInterval => "paper, vote interval (G = 15, delta = 7)",
            Knob::Budget => "evidence, false-alarm budget",
        }
    }

    fn color(self) -> RGBColor {
        match self {
            Knob::Delta => RGBColor(30, 90, 200),
            Knob::VoteInterval => RGBColor(150, 40, 160),
            Knob::Budget => RGBColor(220, 100, 0),
        }
    }
}

/// One setting of one rule.
#[derive(Debug, Clone)]
struct Setting {
    knob: Knob,
    threshold: f64,
    label: String,
    cfg: MonitorConfig,
}

impl Setting {
    fn is_paper_default(&self) -> bool {
        self.cfg == MonitorConfig::default()
    }
}

/// The settings to sweep, each curve from the most permissive threshold to the strictest.
fn settings(a: &SweepArgs, rule: &crate::arg_groups::RuleArgs) -> Result<Vec<Setting>> {
    let paper = monitor_config(None)?;
    let mut out = Vec::new();
    let mut deltas = a.sweep_delta.clone();
    deltas.push(PAPER_DELTA);
    deltas.sort_unstable();
    deltas.dedup();
    for d in deltas {
        if d == 0 {
            bail!("--sweep-delta: each delta must be at least 1, got 0");
        }
        let g = d.checked_mul(2).and_then(|v| v.checked_add(1)).ok_or_else(|| anyhow!("--sweep-delta: {d} is too large"))?;
        let cfg = MonitorConfig { consistency: ConsistencyConfig { g, delta: d }, ..paper };
        cfg.validate().with_context(|| format!("--sweep-delta {d}"))?;
        out.push(Setting { knob: Knob::Delta, threshold: d as f64, label: format!("delta {d}"), cfg });
    }
    let mut votes = a.sweep_vote_interval_s.clone();
    if let Some(v) = votes.iter().find(|v| !(v.is_finite() && **v >= 0.0)) {
        bail!("--sweep-vote-interval-s: each interval must be a number of seconds >= 0, got {v}");
    }
    votes.sort_by(f64::total_cmp);
    votes.dedup();
    for v in votes {
        let cfg = MonitorConfig { vote_interval_ns: (v * 1e9).round() as i64, ..paper };
        cfg.validate().with_context(|| format!("--sweep-vote-interval-s {v}"))?;
        out.push(Setting { knob: Knob::VoteInterval, threshold: v, label: format!("{v} s"), cfg });
    }
    // The interval and the clip are checked before any budget: their errors name their flags.
    rule.evidence(diverwatch_core::evidence::DEFAULT_FALSE_ALARMS_PER_HOUR)?;
    let mut budgets = a.sweep_false_alarms_per_hour.clone();
    if let Some(b) = budgets.iter().find(|b| !(b.is_finite() && **b > 0.0)) {
        bail!("--sweep-false-alarms-per-hour: each budget must be a number > 0, got {b}");
    }
    // Largest budget first: the most permissive end of the curve.
    budgets.sort_by(|x, y| y.total_cmp(x));
    budgets.dedup();
    for b in budgets {
        let e = rule.evidence(b).with_context(|| format!("--sweep-false-alarms-per-hour {b}"))?;
        let cfg = MonitorConfig { rule: DecisionRule::Evidence(e), ..paper };
        cfg.validate().with_context(|| format!("--sweep-false-alarms-per-hour {b}"))?;
        out.push(Setting { knob: Knob::Budget, threshold: b, label: budget_label(b), cfg });
    }
    Ok(out)
}

fn budget_label(b: f64) -> String {
    if b >= 0.01 { format!("{b}/h") } else { format!("{b:e}/h") }
}

/// What the chain hands its monitor stage, in order (see `diverwatch_pipeline::Chain::on_pose`).
enum MonitorCall {
    Seen(KeyExpr, Pose3d),
    Tracked(KeyExpr, TrackedPose2d),
    Prediction(KeyExpr, Prediction),
    Tick,
    Frame(String, i64),
}

/// Replays `recording` through the whole chain with `monitor`, keeping the monitor's calls.
fn trace(recording: &Path, model: LoadedModel, monitor: MonitorConfig) -> Result<(ReplayOutcome, Vec<MonitorCall>)> {
    let reader = RecordingReader::open(recording).with_context(|| format!("cannot replay {}", recording.display()))?;
    let mut driver = Driver::new(Chain::new(model, monitor)?, Pacing::as_fast_as_possible());
    let (mut out, mut calls, mut undecodable) = (ReplayOutcome::default(), Vec::new(), 0);
    driver.run(recorded_inputs(&reader, &mut undecodable)?, &mut |_| {}, &mut |step: Step<'_>| -> Result<()> {
        out.end_ns = out.end_ns.max(step.input.capture_ns());
        out.decisions.extend_from_slice(step.decisions);
        match step.input {
            Input::Pose3d(k, p) => {
                out.poses += 1;
                // The chain: the sighting, then each window's prediction, then a tick.
                calls.push(MonitorCall::Seen(k.clone(), p.clone()));
                for o in step.outputs {
                    if let Output::Prediction(k, p) = o {
                        out.predictions.push((k.robot.clone(), p.track_id, p.window_end_ns, p.label));
                        calls.push(MonitorCall::Prediction(k.clone(), p.clone()));
                    }
                }
                calls.push(MonitorCall::Tick);
            }
            Input::Frame(k, f) => calls.push(MonitorCall::Frame(k.robot.clone(), f.header.capture_ns)),
            Input::Pose2d(k, p) => calls.push(MonitorCall::Tracked(k.clone(), p.clone())),
            Input::Camera(..) | Input::CameraInfo(..) => {}
        }
        Ok(())
    })?;
    out.refused = undecodable + driver.chain().refused;
    Ok((out, calls))
}

/// What a fresh monitor stage with `cfg` decides on `calls`.
fn decide(calls: &[MonitorCall], cfg: MonitorConfig) -> Result<Vec<Decision>> {
    let mut m = MonitorStage::new(cfg)?;
    let mut out = Vec::new();
    for c in calls {
        out.clear();
        // A refused input is refused the same way in the chain (counted there, not decided on).
        match c {
            MonitorCall::Seen(k, p) => {
                let _ = m.on_pose(k, p, &mut out);
            }
            MonitorCall::Prediction(k, p) => {
                let _ = m.on_prediction(k, p, &mut out);
            }
            MonitorCall::Tracked(k, p) => {
                let _ = m.on_tracked(k, p, &mut out);
            }
            MonitorCall::Tick => m.on_tick(&mut out),
            MonitorCall::Frame(robot, t) => m.on_frame(robot, *t, &mut out),
        }
    }
    Ok(m.decisions().to_vec())
}

/// Exact (Garwood) one-sided 95 % upper bound on a Poisson mean after `k` events: the `mu`
/// with P(X <= k | mu) = 0.05 (k = 0: 3.0). Bisection on the CDF, summed in log space so that
/// large means do not underflow.
pub fn poisson_upper95(k: usize) -> f64 {
    let cdf = |mu: f64| {
        let (mut log_term, mut log_sum) = (-mu, -mu);
        for i in 1..=k {
            log_term += mu.ln() - (i as f64).ln();
            let (hi, lo) = if log_sum > log_term { (log_sum, log_term) } else { (log_term, log_sum) };
            log_sum = hi + (lo - hi).exp().ln_1p();
        }
        log_sum.exp()
    };
    let (mut lo, mut hi) = (0.0, 10.0 + 3.0 * k as f64);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if cdf(mid) > 0.05 { lo = mid } else { hi = mid }
    }
    0.5 * (lo + hi)
}

#[derive(Debug, Clone, Serialize)]
struct Point {
    /// The knob's value (delta, seconds, or alarms per diver-hour).
    threshold: f64,
    label: String,
    g: usize,
    delta: usize,
    vote_interval_s: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    stop_threshold_nats: Option<f64>,
    /// The paper's rule as the paper has it (G = 15, delta = 7, every prediction votes): the
    /// same figures as a plain `eval` on these dives.
    paper_default: bool,
    stops: usize,
    missed: usize,
    alert_delay_median_s: Option<f64>,
    alert_delay_p95_s: Option<f64>,
    alert_delay_max_s: Option<f64>,
    false_alarms: usize,
    swimming_diver_hours: f64,
    false_alarms_per_diver_hour: f64,
    /// One-sided 95 % upper bound (exact Poisson) on the false-alarm rate.
    false_alarms_per_diver_hour_upper95: f64,
    /// No stop missed, median and p95 within the goals and the rate's upper bound under 0.1.
    meets_goal: bool,
    /// The stops whose diver stayed in view all 30 s after (what a camera can judge; README).
    stops_in_view: DelayFigures,
    /// As `meets_goal`, with the delay goals held on the stops in view only.
    meets_goal_in_view: bool,
}

impl Point {
    fn new(s: &Setting, r: &EvalReport) -> Self {
        let upper = if r.swimming_diver_hours > 0.0 { poisson_upper95(r.false_alarms) / r.swimming_diver_hours } else { f64::NAN };
        let meets = |stops: usize, missed: usize, median: Option<f64>, p95: Option<f64>| {
            stops > 0 && missed == 0 && median.is_some_and(|m| m <= GOAL_MEDIAN_S) && p95.is_some_and(|p| p <= GOAL_P95_S) && upper < GOAL_FA_PER_HOUR
        };
        let meets_goal = meets(r.stops, r.missed, r.alert_delay_median_s, r.alert_delay_p95_s);
        let v = &r.stops_in_view;
        // Every stop still counts for "missed": a stop out of view must not go unalerted.
        let meets_goal_in_view = r.missed == 0 && meets(v.stops, v.missed, v.median_s, v.p95_s);
        Point {
            threshold: s.threshold,
            label: s.label.clone(),
            g: s.cfg.consistency.g,
            delta: s.cfg.consistency.delta,
            vote_interval_s: secs(s.cfg.vote_interval_ns),
            stop_threshold_nats: match s.cfg.rule {
                DecisionRule::Evidence(e) => Some(e.stop_threshold),
                DecisionRule::Consistency => None,
            },
            paper_default: s.is_paper_default(),
            stops: r.stops,
            missed: r.missed,
            alert_delay_median_s: r.alert_delay_median_s,
            alert_delay_p95_s: r.alert_delay_p95_s,
            alert_delay_max_s: r.alert_delay_max_s,
            false_alarms: r.false_alarms,
            swimming_diver_hours: r.swimming_diver_hours,
            false_alarms_per_diver_hour: r.false_alarms_per_diver_hour,
            false_alarms_per_diver_hour_upper95: upper,
            meets_goal,
            stops_in_view: r.stops_in_view.clone(),
            meets_goal_in_view,
        }
    }
}

#[derive(Debug, Clone, Serialize)]
struct Curve {
    rule: &'static str,
    /// The threshold this curve moves: `delta`, `vote_interval_s` or `false_alarms_per_hour`.
    knob: &'static str,
    /// `observation` (the simulator's 3D observation model) or `camera` (lifted 2D detections).
    path: String,
    description: &'static str,
    /// From the most permissive threshold to the strictest.
    points: Vec<Point>,
    #[serde(skip)]
    kind: Option<Knob>,
}

#[derive(Debug, Clone, Serialize)]
struct PathSummary {
    path: String,
    /// The lifter of the camera path (`None`: the observation path).
    lifter: Option<String>,
    stops: usize,
    swimming_diver_hours: f64,
    window_accuracy: f64,
    window_recall_not_swimming: f64,
    stale_decisions: usize,
}

#[derive(Debug, Clone, Serialize)]
struct Goal {
    missed: usize,
    alert_delay_median_s_at_most: f64,
    alert_delay_p95_s_at_most: f64,
    false_alarms_per_diver_hour_below: f64,
}

#[derive(Debug, Clone, Serialize)]
struct SweepReport {
    synthetic: bool,
    note: &'static str,
    command: String,
    model: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    scenario: Option<String>,
    dives: usize,
    divers_per_dive: usize,
    dive_s: f64,
    seeds: (u64, u64),
    evidence_interval_s: f64,
    /// The evidence rule's clip of each sample's LLR, nats.
    evidence_llr_clip: f64,
    goal: Goal,
    paths: Vec<PathSummary>,
    curves: Vec<Curve>,
}

struct PathRun {
    name: &'static str,
    lifter: Option<PathBuf>,
    /// The full chain at the paper's default: window accuracy, and the check of the replays.
    base: EvalReport,
    /// One per setting.
    reports: Vec<EvalReport>,
}

pub fn run(a: &EvalArgs) -> Result<()> {
    let out_dir = a.sweep.sweep.clone().ok_or_else(|| anyhow!("eval --sweep needs a directory"))?;
    let settings = settings(&a.sweep, &a.rule)?;
    let (dives, scenario) = dive_set(a)?;
    let n_dives = dives.len();
    let first = dives.first().ok_or_else(|| anyhow!("no dives to evaluate"))?;
    let (divers, dive_s, seeds) = (first.divers, first.duration_s, (first.seed, dives.last().map_or(first.seed, |d| d.seed)));
    let mut lift = a.lifter.as_deref().map(|p| RecordingLifter::open(p, &a.lift_timebase)).transpose()?;
    let lifter_id = lift.as_ref().map(RecordingLifter::identity);
    // The observation path unless --sweep-paths leaves it out; the camera path only with
    // --lifter. Each has its own classifier unless --model names one for both.
    let sweep_paths = a.sweep_paths()?;
    let mut model_names = Vec::new();
    for camera in sweep_paths.iter().map(|p| *p == SweepPath::Camera) {
        let path = a.model_for(camera);
        let probe = load_model(&path).with_context(|| format!("--model {}", path.display()))?;
        crate::shared::warn_pose_source(&probe, lifter_id.as_ref().filter(|_| camera));
        let name = format!("{} ({})", probe.card.model, path.display());
        if !model_names.contains(&name) {
            model_names.push(name);
        }
    }
    let model_name = model_names.join(" / ");
    std::fs::create_dir_all(&out_dir).with_context(|| format!("--sweep: cannot create {}", out_dir.display()))?;
    // The font first: a missing font should fail before minutes of dives, not after.
    crate::shared::register_font()?;
    let (_tmp, dir) = a.work_dir()?;
    let paper = monitor_config(None)?;
    let mut paths: Vec<PathRun> = sweep_paths
        .iter()
        .map(|p| {
            let (name, lifter) = match p {
                SweepPath::Observation => ("observation", None),
                SweepPath::Camera => ("camera", a.lifter.clone()),
            };
            PathRun { name, lifter, base: EvalReport::default(), reports: vec![EvalReport::default(); settings.len()] }
        })
        .collect();
    let bar = ProgressBar::new(dives.len() as u64);
    bar.set_style(ProgressStyle::with_template("sweep {bar:30} {pos}/{len} dives, {elapsed} [{msg}]").unwrap_or_else(|_| ProgressStyle::default_bar()));
    for cfg in dives {
        let seed = cfg.seed;
        let sim_out = dir.join(format!("dive-{seed}.mcap"));
        let summary = write_dive(cfg, ROBOT, &sim_out)?;
        let truth = truth(&RecordingReader::open(&sim_out)?)?;
        for p in &mut paths {
            let input = match (&mut lift, &p.lifter) {
                (Some(l), Some(_)) => l.lift(&sim_out, dir.join(format!("lifted-{seed}.mcap")))?,
                _ => sim_out.clone(),
            };
            let (outcome, calls) = trace(&input, load_model(&a.model_for(p.lifter.is_some()))?, paper)?;
            if a.keep.is_none() && input != sim_out {
                let _ = std::fs::remove_file(&input);
            }
            // The replayed monitor must decide exactly what the chain's own monitor did.
            if decide(&calls, paper)? != outcome.decisions {
                bail!("internal check failed: the monitor replay of dive {seed} ({} path) differs from the chain's decisions", p.name);
            }
            score_dive(&mut p.base, seed, &summary.stops, &truth, &outcome, &paper);
            for (s, r) in settings.iter().zip(&mut p.reports) {
                let decided = ReplayOutcome { decisions: decide(&calls, s.cfg)?, end_ns: outcome.end_ns, ..ReplayOutcome::default() };
                score_dive(r, seed, &summary.stops, &truth, &decided, &s.cfg);
            }
        }
        if a.keep.is_none() {
            let _ = std::fs::remove_file(&sim_out);
        }
        bar.inc(1);
    }
    bar.finish();

    let mut report = SweepReport {
        synthetic: true,
        note: "SYNTHETIC: simulated dives, not real divers",
        // The program's own path says nothing about the run (and differs per machine).
        command: std::iter::once("diverwatch".to_string()).chain(std::env::args().skip(1)).collect::<Vec<_>>().join(" "),
        model: model_name,
        scenario,
        dives: n_dives,
        divers_per_dive: divers,
        dive_s,
        seeds,
        evidence_interval_s: a.rule.evidence_interval_s,
        evidence_llr_clip: a.rule.evidence_llr_clip,
        goal: Goal {
            missed: 0,
            alert_delay_median_s_at_most: GOAL_MEDIAN_S,
            alert_delay_p95_s_at_most: GOAL_P95_S,
            false_alarms_per_diver_hour_below: GOAL_FA_PER_HOUR,
        },
        paths: Vec::new(),
        curves: Vec::new(),
    };
    for p in &mut paths {
        p.base.finish();
        report.paths.push(PathSummary {
            path: p.name.to_string(),
            lifter: p.lifter.as_ref().map(|l| l.display().to_string()),
            stops: p.base.stops,
            swimming_diver_hours: p.base.swimming_diver_hours,
            window_accuracy: p.base.window_accuracy,
            window_recall_not_swimming: p.base.window_recall_not_swimming,
            stale_decisions: p.base.stale_decisions,
        });
        for knob in Knob::ALL {
            let mut points = Vec::new();
            for (s, r) in settings.iter().zip(&mut p.reports) {
                if s.knob == knob {
                    r.finish();
                    points.push(Point::new(s, r));
                }
            }
            if !points.is_empty() {
                report.curves.push(Curve {
                    rule: knob.rule(),
                    knob: knob.name(),
                    path: p.name.to_string(),
                    description: knob.description(),
                    points,
                    kind: Some(knob),
                });
            }
        }
    }
    print_table(&report);
    let json = out_dir.join("operating-curve.json");
    std::fs::write(&json, serde_json::to_string_pretty(&report)?).with_context(|| format!("cannot write {}", json.display()))?;
    let png = out_dir.join("operating-curve.png");
    plot::draw(&png, &report).map_err(|e| anyhow!("cannot draw {}: {e}", png.display()))?;
    println!("operating curve written to {} and {}", json.display(), png.display());
    Ok(())
}

fn fmt_s(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_string(), |v| format!("{v:.1} s"))
}

fn print_table(r: &SweepReport) {
    println!(
        "\nSYNTHETIC DATA: operating curve on {} simulated dives (seeds {}-{}), {} divers each, {:.0} s each; model {}",
        r.dives, r.seeds.0, r.seeds.1, r.divers_per_dive, r.dive_s, r.model
    );
    for p in &r.paths {
        println!(
            "{} path{}: {} stops, {:.2} swimming diver-hours, window accuracy {:.1} % (not-swimming recall {:.1} %)",
            p.path,
            p.lifter.as_ref().map_or(String::new(), |l| format!(" (lifter {l})")),
            p.stops,
            p.swimming_diver_hours,
            100.0 * p.window_accuracy,
            100.0 * p.window_recall_not_swimming
        );
    }
    for c in &r.curves {
        println!("\n{} path, {} ({})", c.path, c.knob, c.description);
        println!(
            "{:<14} {:>8} {:>9} {:>9} {:>9} {:>8} {:>10} {:>10} {:>22}",
            "threshold", "missed", "median", "p95", "max", "alarms", "FA / h", "FA / h 95%", "in view: median, p95"
        );
        for pt in &c.points {
            let v = &pt.stops_in_view;
            println!(
                "{:<14} {:>8} {:>9} {:>9} {:>9} {:>8} {:>10.2} {:>10.2} {:>22}{}{}",
                pt.label,
                format!("{}/{}", pt.missed, pt.stops),
                fmt_s(pt.alert_delay_median_s),
                fmt_s(pt.alert_delay_p95_s),
                fmt_s(pt.alert_delay_max_s),
                pt.false_alarms,
                pt.false_alarms_per_diver_hour,
                pt.false_alarms_per_diver_hour_upper95,
                format!("{}, {}", fmt_s(v.median_s), fmt_s(v.p95_s)),
                if pt.paper_default { "  <- paper (G = 15, delta = 7)" } else { "" },
                if pt.meets_goal {
                    "  GOAL MET"
                } else if pt.meets_goal_in_view {
                    "  GOAL MET (stops in view)"
                } else {
                    ""
                }
            );
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn poisson_upper_bounds_match_the_tables() {
        // Garwood's exact bounds: 0 events -> -ln 0.05 = 2.996; 10 events -> chi2(0.95; 22) / 2.
        assert!((poisson_upper95(0) - 2.9957).abs() < 1e-3, "{}", poisson_upper95(0));
        assert!((poisson_upper95(1) - 4.7439).abs() < 1e-3, "{}", poisson_upper95(1));
        assert!((poisson_upper95(10) - 16.962).abs() < 1e-2, "{}", poisson_upper95(10));
        // Large counts: near k + 1.645 sqrt(k) + 1, and no underflow.
        let u = poisson_upper95(1000);
        assert!(u > 1050.0 && u < 1056.0, "{u}");
    }

    fn args(delta: &[usize], votes: &[f64], budgets: &[f64]) -> SweepArgs {
        SweepArgs {
            sweep: Some(PathBuf::from("out")),
            sweep_delta: delta.to_vec(),
            sweep_vote_interval_s: votes.to_vec(),
            sweep_false_alarms_per_hour: budgets.to_vec(),
            sweep_paths: Vec::new(),
        }
    }

    fn rule(interval_s: f64, clip: f64) -> crate::arg_groups::RuleArgs {
        crate::arg_groups::RuleArgs { rule: "paper".into(), false_alarms_per_hour: 0.1, evidence_interval_s: interval_s, evidence_llr_clip: clip }
    }

    #[test]
    fn settings_run_from_permissive_to_strict_and_always_hold_the_paper_point() {
        let s = settings(&args(&[20, 3], &[1.0, 0.0], &[1e-3, 1.0]), &rule(0.5, 6.0)).unwrap();
        let labels: Vec<&str> = s.iter().map(|s| s.label.as_str()).collect();
        assert_eq!(labels, ["delta 3", "delta 7", "delta 20", "0 s", "1 s", "1/h", "1e-3/h"]);
        // delta 7 at G = 15 and vote interval 0 are the paper's rule itself.
        let defaults: Vec<&str> = s.iter().filter(|s| s.is_paper_default()).map(|s| s.label.as_str()).collect();
        assert_eq!(defaults, ["delta 7", "0 s"]);
        assert_eq!(s[2].cfg.consistency, ConsistencyConfig { g: 41, delta: 20 });
        // A smaller budget is a higher stop threshold.
        let th = |i: usize| match s[i].cfg.rule {
            DecisionRule::Evidence(e) => e.stop_threshold,
            DecisionRule::Consistency => f64::NAN,
        };
        assert!(th(6) > th(5), "{} {}", th(5), th(6));
        // The evidence points take the interval and the clip of the flags.
        for i in [5, 6] {
            let DecisionRule::Evidence(e) = s[i].cfg.rule else { panic!("{:?}", s[i]) };
            assert_eq!((e.sample_interval_ns, e.llr_clip), (500_000_000, 6.0));
        }
    }

    #[test]
    fn bad_sweep_values_are_refused_naming_the_flag() {
        let e = settings(&args(&[0], &[], &[]), &rule(0.5, 3.0)).unwrap_err();
        assert!(format!("{e:#}").contains("--sweep-delta"), "{e:#}");
        let e = settings(&args(&[], &[-1.0], &[]), &rule(0.5, 3.0)).unwrap_err();
        assert!(format!("{e:#}").contains("--sweep-vote-interval-s"), "{e:#}");
        let e = settings(&args(&[], &[], &[0.0]), &rule(0.5, 3.0)).unwrap_err();
        assert!(format!("{e:#}").contains("--sweep-false-alarms-per-hour"), "{e:#}");
        let e = settings(&args(&[], &[], &[f64::NAN]), &rule(0.5, 3.0)).unwrap_err();
        assert!(format!("{e:#}").contains("--sweep-false-alarms-per-hour"), "{e:#}");
        let e = settings(&args(&[], &[], &[1.0]), &rule(0.0, 3.0)).unwrap_err();
        assert!(format!("{e:#}").contains("--evidence-interval-s"), "{e:#}");
        let e = settings(&args(&[], &[], &[1.0]), &rule(0.5, -1.0)).unwrap_err();
        assert!(format!("{e:#}").contains("--evidence-llr-clip"), "{e:#}");
    }
}
