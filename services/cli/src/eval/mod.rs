//! `diverwatch eval`: the safety figures the paper never measured. Held-out simulated dives
//! (synthetic; seeds far from the training seeds, so divers never seen in training) are
//! recorded to MCAP and replayed through the full downstream chain (`crate::replay`, the same
//! stage objects the services run); the alerts are scored against the ground truth:
//!
//! - time from the true stop to the alert (median, p95, max) and stops missed;
//! - false alarms (a stop alert for a diver who had not stopped) per diver-hour of swimming;
//! - time from a diver leaving view to LOST;
//! - stale-pipeline decisions (there should be none: the pipeline is whole).
//!
//! `eval --sweep DIR` instead runs each decision rule over a range of thresholds on the same
//! dives: the operating curve ([`sweep`]).

pub(crate) mod score;
pub mod sweep;

use crate::arg_groups::TimebaseArgs;
use crate::lifted_recording::RecordingLifter;
use crate::replay::replay_file;
use crate::shared::{DEFAULT_CAMERA_MODEL, DEFAULT_MODEL, monitor_config, secs};
use crate::simulate::{dive_config, write_dive};
use crate::zoo::load_model;
use anyhow::{Context, Result, anyhow, bail};
use clap::Args;
use diverwatch_recording::RecordingReader;
use diverwatch_sim::{Scenario, ScenarioFile, SimConfig, dive_configs};
use indicatif::{ProgressBar, ProgressStyle};
pub use score::{AFTER_STOP_S, DelayFigures, EvalReport, FalseAlarm, StopResult};
use score::{score_dive, truth};
use std::collections::BTreeMap;
use std::path::PathBuf;

#[derive(Debug, Clone, Args)]
pub struct EvalArgs {
    /// Classifier to evaluate [default: models/default/cnn_cw-limbs, or with --lifter the camera
    /// path's models/default/cnn_cw-limbs-lifted; `--sweep --lifter` uses each on its path].
    #[arg(long)]
    pub model: Option<PathBuf>,
    /// Simulated dives; diver 0 of each stops once (so this many stops).
    #[arg(long, default_value_t = 50)]
    pub dives: usize,
    /// Divers per dive (the others swim throughout, hard negatives included).
    #[arg(long, default_value_t = 3)]
    pub divers: usize,
    /// Length of each dive, seconds.
    #[arg(long, default_value_t = 180.0)]
    pub duration: f64,
    /// Seed of the first dive; dive i uses seed + i. The default is far from the training
    /// seeds (scripts/train_default_models.sh uses 1000-1044).
    #[arg(long, default_value_t = 900_000)]
    pub seed: u64,
    /// Interval of the consistency check's votes, seconds (0: every prediction votes; default:
    /// the monitor's).
    #[arg(long)]
    pub vote_interval_s: Option<f64>,
    #[command(flatten)]
    pub rule: crate::arg_groups::RuleArgs,
    /// Write the figures (and every stop's delay) as JSON here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// Lift the 3D poses from the simulated detector's 2D tracks with this lifter (a model
    /// directory or ONNX file) instead of using the simulator's observation model: the whole
    /// chain a camera feeds, 2D detections -> lifter -> features -> classifier -> monitor.
    /// With --sweep, the camera path is swept beside the observation path (both curves).
    #[arg(long)]
    pub lifter: Option<PathBuf>,
    #[command(flatten)]
    pub lift_timebase: TimebaseArgs,
    /// Keep the simulated dives and the replays' outputs here (otherwise a temporary dir).
    #[arg(long)]
    pub keep: Option<PathBuf>,
    /// Evaluate on the dives a scenario file describes (see scenarios/README.md): its whole
    /// simulator configuration, one dive per seed of its `[eval] dives` (one dive without that
    /// table). The file sets the seeds, divers and duration, so --dives, --seed, --divers and
    /// --duration are refused with it.
    #[arg(long, value_name = "FILE.toml", conflicts_with_all = ["dives", "seed", "divers", "duration"])]
    pub scenario: Option<PathBuf>,
    #[command(flatten)]
    pub sweep: SweepArgs,
}

/// `eval --sweep`'s arguments (the sweep itself is [`sweep`], which reads these).
#[derive(Debug, Clone, Args)]
pub struct SweepArgs {
    /// Sweep the decision rules over their thresholds on the same dives and write
    /// DIR/operating-curve.json and DIR/operating-curve.png (the operating curve: delay against
    /// false alarms per diver-hour). Each dive is simulated and classified once per path; its
    /// predictions are replayed through the monitor per setting. The sweep sets the rule, its
    /// threshold and the vote interval itself, so --rule, --false-alarms-per-hour,
    /// --vote-interval-s and --json are refused with it; --evidence-interval-s, --scenario,
    /// --keep and --model are honoured. With --lifter, the camera path (2D detections -> that
    /// lifter) is swept beside the observation path: one run gives both paths' curves.
    #[arg(long, value_name = "DIR", conflicts_with_all = ["rule", "false_alarms_per_hour", "vote_interval_s", "json"])]
    pub sweep: Option<PathBuf>,
    /// With --sweep: the paper rule's delta values, comma-separated (G = 2 delta + 1, every
    /// prediction votes); delta 7 (the paper's G = 15) is always included: the marked point.
    #[arg(long, value_delimiter = ',', default_values_t = [2usize, 3, 5, 7, 10, 15, 20, 30, 50], requires = "sweep")]
    pub sweep_delta: Vec<usize>,
    /// With --sweep: the vote intervals of the paper rule at G = 15, delta = 7, comma-separated
    /// seconds (0: every prediction votes, the paper's).
    #[arg(long, value_delimiter = ',', default_values_t = [0.0, 0.25, 0.5, 1.0, 2.0], requires = "sweep", allow_negative_numbers = true)]
    pub sweep_vote_interval_s: Vec<f64>,
    /// With --sweep: the evidence rule's false-alarm budgets (its --false-alarms-per-hour) per
    /// diver-hour, comma-separated.
    #[arg(long, value_delimiter = ',', default_values_t = [10.0, 1.0, 0.1, 0.01, 1e-3, 1e-4, 1e-5, 1e-6], requires = "sweep", allow_negative_numbers = true)]
    pub sweep_false_alarms_per_hour: Vec<f64>,
    /// With --sweep: the paths to sweep, comma-separated [default: observation, and camera with
    /// --lifter]. `camera` alone (with --lifter) skips the observation path's classification,
    /// a third of a long sweep's time.
    #[arg(long, value_delimiter = ',', value_enum, requires = "sweep")]
    pub sweep_paths: Vec<SweepPath>,
}

/// A path `eval --sweep` can sweep.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum SweepPath {
    /// The simulator's 3D observation model.
    Observation,
    /// 2D detections -> the `--lifter`.
    Camera,
}

impl EvalArgs {
    /// The paths `eval --sweep` runs, in order (observation first): `--sweep-paths` when given,
    /// else the observation path and, with `--lifter`, the camera path.
    pub(crate) fn sweep_paths(&self) -> Result<Vec<SweepPath>> {
        let asked = &self.sweep.sweep_paths;
        if asked.contains(&SweepPath::Camera) && self.lifter.is_none() {
            bail!("--sweep-paths camera needs --lifter (the camera path's lifter)");
        }
        let all = [SweepPath::Observation, SweepPath::Camera];
        Ok(all.into_iter().filter(|p| if asked.is_empty() { *p == SweepPath::Observation || self.lifter.is_some() } else { asked.contains(p) }).collect())
    }
}

impl EvalArgs {
    /// Where the dives and the replays' outputs go: `--keep`, else a temporary directory that
    /// lives as long as the returned guard.
    pub(crate) fn work_dir(&self) -> Result<(tempfile::TempDir, PathBuf)> {
        let tmp = tempfile::tempdir().context("cannot create a temporary directory")?;
        let dir = match &self.keep {
            Some(d) => {
                std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
                d.clone()
            }
            None => tmp.path().to_path_buf(),
        };
        Ok((tmp, dir))
    }

    /// The classifier of one path: `--model` when given, else that path's shipped default.
    pub fn model_for(&self, camera: bool) -> PathBuf {
        match (&self.model, camera) {
            (Some(m), _) => m.clone(),
            (None, false) => PathBuf::from(DEFAULT_MODEL),
            (None, true) => PathBuf::from(DEFAULT_CAMERA_MODEL),
        }
    }
}

/// The dives to evaluate on, one configuration each (in seed order), and the scenario's name
/// when they come from a file.
pub(crate) fn dive_set(a: &EvalArgs) -> Result<(Vec<SimConfig>, Option<String>)> {
    match &a.scenario {
        Some(p) => {
            let f = ScenarioFile::load(p).with_context(|| format!("--scenario {}", p.display()))?;
            if f.sim.scenario != Scenario::Dive {
                return Err(anyhow!(
                    "--scenario {}: eval scores dives in which diver 0 stops once (`scenario = \"dive\"`), not `scenario = \"{}\"`",
                    p.display(),
                    f.sim.scenario.name()
                ));
            }
            Ok((f.dives().collect(), Some(f.name)))
        }
        None => {
            if a.dives == 0 {
                return Err(anyhow!("--dives must be at least 1"));
            }
            let base = dive_config(a.seed, a.divers, a.duration, "dive")?;
            Ok((dive_configs(&base, a.seed..a.seed + a.dives as u64).collect(), None))
        }
    }
}

/// The robot name of the simulated dives' key expressions.
pub(crate) const ROBOT: &str = "sim-auv";

/// `diverwatch eval` without `--sweep` (the command's dispatcher sends `--sweep` to
/// [`sweep::run`]).
pub fn run(a: EvalArgs) -> Result<()> {
    if a.sweep.sweep.is_some() {
        bail!("--sweep is run by the sweep module, not by eval::run");
    }
    let (dives, scenario) = dive_set(&a)?;
    let first = dives.first().ok_or_else(|| anyhow!("no dives to evaluate"))?;
    let (divers, dive_s, seeds) = (first.divers, first.duration_s, (first.seed, dives.last().map_or(first.seed, |d| d.seed)));
    let mut lift = a.lifter.as_deref().map(|p| RecordingLifter::open(p, &a.lift_timebase)).transpose()?;
    let model_path = a.model_for(a.lifter.is_some());
    let probe = load_model(&model_path).with_context(|| format!("--model {}", model_path.display()))?;
    let model_name = format!("{} ({})", probe.card.model, model_path.display());
    let (window_steps, window_dt_s) = (probe.card.n, probe.card.dt);
    crate::shared::warn_pose_source(&probe, lift.as_ref().map(RecordingLifter::identity).as_ref());
    drop(probe);
    let (_tmp, dir) = a.work_dir()?;
    let mut r = EvalReport {
        model: model_name,
        scenario,
        synthetic: true,
        dives: dives.len(),
        divers_per_dive: divers,
        dive_s,
        seeds,
        window_steps,
        window_dt_s,
        ..EvalReport::default()
    };
    let monitor = a.rule.apply(monitor_config(a.vote_interval_s)?)?;
    r.rule = crate::arg_groups::RuleArgs::describe(&monitor);
    r.lifter = a.lifter.as_ref().map(|p| p.display().to_string());
    r.vote_interval_s = secs(monitor.vote_interval_ns);
    let bar = ProgressBar::new(dives.len() as u64);
    bar.set_style(ProgressStyle::with_template("eval {bar:30} {pos}/{len} dives, {elapsed} [{msg}]").unwrap_or_else(|_| ProgressStyle::default_bar()));
    for cfg in dives {
        let seed = cfg.seed;
        let sim_out = dir.join(format!("dive-{seed}.mcap"));
        let summary = write_dive(cfg, ROBOT, &sim_out)?;
        let model = load_model(&model_path)?;
        let out = a.keep.as_ref().map(|_| dir.join(format!("replay-{seed}.mcap")));
        let replayed = match &mut lift {
            Some(l) => l.lift(&sim_out, dir.join(format!("lifted-{seed}.mcap")))?,
            None => sim_out.clone(),
        };
        let outcome = replay_file(&replayed, model, monitor, out.as_deref())?;
        if a.keep.is_none() && replayed != sim_out {
            let _ = std::fs::remove_file(&replayed);
        }
        let reader = RecordingReader::open(&sim_out)?;
        score_dive(&mut r, seed, &summary.stops, &truth(&reader)?, &outcome, &monitor);
        if a.keep.is_none() {
            let _ = std::fs::remove_file(&sim_out);
        }
        bar.set_message(format!(
            "{} stops, {} missed, {} false alarms",
            r.stops,
            r.stop_results.iter().filter(|s| s.alert_after_s.is_none()).count(),
            r.false_alarms
        ));
        bar.inc(1);
    }
    bar.finish();
    r.finish();
    print_report(&r);
    if let Some(p) = &a.json {
        std::fs::write(p, serde_json::to_string_pretty(&r)?).with_context(|| format!("cannot write {}", p.display()))?;
        println!("figures written to {}", p.display());
    }
    Ok(())
}

fn fmt_s(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_string(), |v| format!("{v:.1} s"))
}

fn print_report(r: &EvalReport) {
    let verdict = |ok: bool| if ok { "met" } else { "NOT MET" };
    let dives = match &r.scenario {
        Some(name) => format!("scenario {name}: {}", r.dives),
        None => format!("{}", r.dives),
    };
    println!(
        "\nSYNTHETIC DATA: {dives} held-out simulated dives (seeds {}-{}), {} divers each, {:.0} s each; model {}; consistency check G = 15, delta = 7, one vote per {:.1} s",
        r.seeds.0, r.seeds.1, r.divers_per_dive, r.dive_s, r.model, r.vote_interval_s
    );
    if let Some(rule) = &r.rule {
        println!("decided by the {rule} (not the consistency check above)");
    }
    match &r.lifter {
        Some(l) => println!("3D poses: lifted by {l} from the simulated detector's 2D tracks"),
        None => println!("3D poses: the simulator's observation model (no lifter)"),
    }
    println!("{:<44} {:>12} {:>12} {:>8}", "figure", "measured", "goal", "");
    let med = r.alert_delay_median_s;
    let p95 = r.alert_delay_p95_s;
    println!("{:<44} {:>12} {:>12} {:>8}", "stops", r.stops, ">= 50", verdict(r.stops >= 50));
    println!("{:<44} {:>12} {:>12} {:>8}", "stops missed", r.missed, "0", verdict(r.missed == 0));
    println!("{:<44} {:>12} {:>12} {:>8}", "time from stop to alert, median", fmt_s(med), "<= 4 s", verdict(med.is_some_and(|m| m <= 4.0)));
    println!("{:<44} {:>12} {:>12} {:>8}", "time from stop to alert, p95", fmt_s(p95), "<= 7 s", verdict(p95.is_some_and(|m| m <= 7.0)));
    println!("{:<44} {:>12} {:>12}", "time from stop to alert, max", fmt_s(r.alert_delay_max_s), "");
    let part = |label: &str, f: &DelayFigures| {
        println!("{:<44} {:>12}", format!("{label}: stops, missed"), format!("{}, {}", f.stops, f.missed));
        println!("{:<44} {:>12}", format!("{label}: median, p95"), format!("{} {}", fmt_s(f.median_s), fmt_s(f.p95_s)));
    };
    part(&format!("in view all {AFTER_STOP_S:.0} s after the stop"), &r.stops_in_view);
    part("out of view some of that time", &r.stops_leaving_view);
    part("first alert of any kind (stop or LOST)", &r.any_alert);
    println!("{:<44} {:>12.2} {:>12} {:>8}", "swimming, diver-hours", r.swimming_diver_hours, ">= 5", verdict(r.swimming_diver_hours >= 5.0));
    println!("{:<44} {:>12} {:>12}", "false alarms", r.false_alarms, "");
    println!(
        "{:<44} {:>12.2} {:>12} {:>8}",
        "false alarms per diver-hour",
        r.false_alarms_per_diver_hour,
        "< 0.1",
        verdict(r.false_alarms_per_diver_hour < 0.1)
    );
    println!(
        "{:<44} {:>12} {:>12}",
        "LOST alerts, diver not stopped (per div.-h)",
        format!("{} ({:.2})", r.lost_alerts_swimming, r.lost_alerts_swimming_per_diver_hour),
        ""
    );
    println!("{:<44} {:>12} {:>12}", "  of them, diver in view half the time before", r.lost_alerts_swimming_in_view, "");
    println!("{:<44} {:>12} {:>12}", "divers leaving view (> LOST time + 1 s)", r.left_view, "");
    println!("{:<44} {:>12} {:>12}", "time from leaving view to LOST, median", fmt_s(r.lost_delay_median_s), "");
    println!("{:<44} {:>12} {:>12}", "time from leaving view to LOST, max", fmt_s(r.lost_delay_max_s), "");
    println!("{:<44} {:>12} {:>12}", "stale-pipeline decisions", r.stale_decisions, "0");
    println!("{:<44} {:>11.1}% {:>12}", "window accuracy vs ground truth", 100.0 * r.window_accuracy, "");
    println!("{:<44} {:>11.1}% {:>12}", "window recall of not swimming", 100.0 * r.window_recall_not_swimming, "");
    // Labelled as the training set labels windows (the figures above label by the truth at
    // the window's end).
    if let (Some(a), Some(n)) = (r.window_accuracy_majority, r.window_recall_not_swimming_majority) {
        println!("{:<44} {:>11.1}% {:>12}", "window accuracy, majority labels", 100.0 * a, "");
        println!("{:<44} {:>11.1}% {:>12}", "window recall of not swimming, majority", 100.0 * n, "");
    }
    let mut by_activity: BTreeMap<&str, usize> = BTreeMap::new();
    for f in &r.false_alarm_list {
        *by_activity.entry(f.activity.as_str()).or_default() += 1;
    }
    if !by_activity.is_empty() {
        println!("false alarms by what the diver was doing: {by_activity:?}");
    }
    // Against how much swimming each band holds (ground truth): where the alarms come from.
    for (what, bands) in [("range", &r.false_alarms_by.range), ("view angle from end-on", &r.false_alarms_by.end_on), ("activity", &r.false_alarms_by.activity)]
    {
        if bands.is_empty() {
            continue;
        }
        let cells: Vec<String> = bands
            .iter()
            .map(|b| format!("{} {} in {:.2} h ({:.2} / h)", b.band, b.false_alarms, b.swimming_diver_hours, b.false_alarms_per_diver_hour))
            .collect();
        println!("false alarms per swimming diver-hour by {what}: {}", cells.join(", "));
    }
    if let Some(name) = &r.scenario {
        // One scenario per run: its line of the by-scenario table.
        println!(
            "false alarms by scenario: {name}: {} in {:.2} swimming diver-hours ({:.2} per diver-hour)",
            r.false_alarms, r.swimming_diver_hours, r.false_alarms_per_diver_hour
        );
    }
}
