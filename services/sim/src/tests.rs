//! Whole-simulator tests: determinism, time base, labels, kinematics, visibility and noise
//! statistics. Each one fails if the property it names is broken.

use super::*;

fn run(cfg: SimConfig) -> (Vec<SimFrame>, Vec<DiverProfile>) {
    let sim = Simulator::new(cfg).expect("valid config");
    let profiles = sim.divers().to_vec();
    (sim.collect(), profiles)
}

fn trials(seed: u64, divers: usize, duration_s: f64) -> SimConfig {
    SimConfig { seed, divers, duration_s, scenario: Scenario::Trials, ..SimConfig::default() }
}

fn mid(a: [f64; 3], b: [f64; 3]) -> Vector3<f64> {
    (Vector3::from(a) + Vector3::from(b)) / 2.0
}

#[test]
fn same_seed_same_frames_different_seed_different_frames() {
    let (a, pa) = run(trials(42, 2, 40.0));
    let (b, pb) = run(trials(42, 2, 40.0));
    assert_eq!(a, b);
    assert_eq!(pa, pb);
    let (c, _) = run(trials(43, 2, 40.0));
    assert_ne!(a[10].divers[0].truth_world, c[10].divers[0].truth_world);
    assert_ne!(a.iter().map(|f| f.capture_ns).collect::<Vec<_>>(), c.iter().map(|f| f.capture_ns).collect::<Vec<_>>());
}

#[test]
fn a_diver_does_not_depend_on_how_many_others_there_are() {
    let (one, _) = run(trials(5, 1, 20.0));
    let (three, _) = run(trials(5, 3, 20.0));
    assert_eq!(one.len(), three.len());
    for (x, y) in one.iter().zip(three.iter()) {
        assert_eq!(x.divers[0].truth_world, y.divers[0].truth_world);
        assert_eq!(x.divers[0].swimming, y.divers[0].swimming);
    }
}

#[test]
fn capture_times_increase_with_jitter_and_occasional_drops() {
    let cfg = trials(1, 1, 600.0);
    let period = cfg.period_ns();
    let max_jitter = (cfg.noise.timestamp_jitter_max_ms * 1e6) as i64;
    let (frames, _) = run(cfg);
    let mut drops = 0;
    let mut off_grid = 0;
    for w in frames.windows(2) {
        let gap = w[1].capture_ns - w[0].capture_ns;
        assert!(gap > 0, "not strictly increasing at frame {}", w[1].frame_index);
        let slots = w[1].frame_index - w[0].frame_index;
        assert!(slots == 1 || slots == 2, "{slots}");
        let nominal = period * slots as i64;
        assert!((gap - nominal).abs() <= 2 * max_jitter + 1, "gap {gap}");
        if slots == 2 {
            drops += 1;
        }
        if gap != nominal {
            off_grid += 1;
        }
    }
    // 6000 slots at 0.5 % drop rate: ~30 expected.
    assert!((10..=60).contains(&drops), "{drops} dropped frames");
    assert!(off_grid > frames.len() / 2, "timestamps are not jittered");
    assert!(frames[0].capture_ns >= 0);
}

#[test]
fn dive_labels_switch_at_the_stop_in_the_middle_third() {
    for seed in 0..4 {
        let cfg = SimConfig { seed, divers: 3, duration_s: 120.0, scenario: Scenario::Dive, ..SimConfig::default() };
        let end_ns = cfg.end_ns();
        let (frames, profiles) = run(cfg);
        assert_eq!(profiles[0].stop_ns.len(), 1);
        let stop = profiles[0].stop_ns[0];
        assert!(stop >= end_ns / 3 && stop <= 2 * end_ns / 3, "stop {stop} not in the middle third");
        for f in &frames {
            let d0 = &f.divers[0];
            assert_eq!(d0.stop_ns, Some(stop));
            assert_eq!(d0.swimming, f.capture_ns < stop, "frame at {} with stop {stop}", f.capture_ns);
            if !d0.swimming {
                assert!(d0.activity == "ceasing" || d0.activity == "drift", "{}", d0.activity);
            }
            for other in &f.divers[1..] {
                assert!(other.swimming && other.stop_ns.is_none());
            }
        }
        assert!(profiles[1..].iter().all(|p| p.stop_ns.is_empty()));
        // The cease lasts 0.3-1 s, then drift to the end.
        let cease: Vec<_> = frames.iter().filter(|f| f.divers[0].activity == "ceasing").collect();
        assert!((2..=11).contains(&cease.len()), "{} ceasing frames", cease.len());
        assert_eq!(frames.last().map(|f| f.divers[0].activity), Some("drift"));
    }
}

#[test]
fn forced_stop_time_is_honoured() {
    let cfg = SimConfig { seed: 9, duration_s: 60.0, stop_at_s: Some(12.5), ..SimConfig::default() };
    let (frames, profiles) = run(cfg);
    assert_eq!(profiles[0].stop_ns, vec![12_500_000_000]);
    let first_still = frames.iter().find(|f| !f.divers[0].swimming).map(|f| f.capture_ns);
    assert!(first_still.is_some_and(|t| (12_500_000_000..12_650_000_000).contains(&t)), "{first_still:?}");
}

#[test]
fn trials_alternate_swimming_and_still_with_all_postures() {
    let (frames, profiles) = run(trials(3, 2, 400.0));
    for (k, p) in profiles.iter().enumerate() {
        assert!(p.stop_ns.len() >= 10, "diver {k}: {} stops", p.stop_ns.len());
        // Every swimming -> still transition is a listed stop, and vice versa.
        let mut onsets = Vec::new();
        for w in frames.windows(2) {
            if w[0].divers[k].swimming && !w[1].divers[k].swimming {
                onsets.push(w[1].capture_ns);
                let s = w[1].divers[k].stop_ns.expect("still frames carry their stop");
                assert!(s > w[0].capture_ns && s <= w[1].capture_ns);
            }
        }
        assert_eq!(onsets.len(), p.stop_ns.len());
    }
    let mut postures = std::collections::HashSet::new();
    let mut activities = std::collections::HashSet::new();
    for f in &frames {
        for d in &f.divers {
            postures.insert(d.posture);
            activities.insert(d.activity);
        }
    }
    assert_eq!(postures.len(), 4, "{postures:?}");
    for a in ["flutter_kick", "frog_kick", "ceasing", "drift", "hover", "glide"] {
        assert!(activities.contains(a), "{a} missing from {activities:?}");
    }
}

#[test]
fn bones_keep_their_anthropometric_lengths() {
    let (frames, profiles) = run(trials(4, 2, 120.0));
    for (k, p) in profiles.iter().enumerate() {
        assert!((1.55..=1.95).contains(&p.height_m));
        let lengths = p.anthropometry.rigid_bone_lengths();
        for f in &frames {
            let j = &f.divers[k].truth_world;
            for ((a, b), l) in RIGID_BONES.iter().zip(lengths) {
                let d = (Vector3::from(j[*a]) - Vector3::from(j[*b])).norm();
                assert!((d - l).abs() < 1e-9, "bone {a}-{b}: {d} vs {l}");
            }
            // The camera-frame copy is a rigid transform of the world one.
            let jc = &f.divers[k].truth_camera;
            let d = (Vector3::from(jc[0]) - Vector3::from(jc[1])).norm();
            assert!((d - lengths[0]).abs() < 1e-9);
            assert!(j.iter().chain(jc.iter()).flatten().all(|v| v.is_finite()));
        }
    }
    // Different divers have different bodies.
    assert_ne!(profiles[0].anthropometry, profiles[1].anthropometry);
}

#[test]
fn in_view_divers_project_into_the_image_and_keypoints_follow_truth() {
    let cfg = trials(6, 2, 300.0);
    let cam = cfg.camera.clone();
    let (frames, _) = run(cfg);
    let (mut in_view, mut total) = (0usize, 0usize);
    let mut errors = Vec::new();
    for f in &frames {
        for d in &f.divers {
            total += 1;
            if !d.in_view {
                assert!(d.observed_2d.is_none() && d.observed_3d.is_none());
                continue;
            }
            in_view += 1;
            let projected: Vec<_> = d.truth_camera.iter().map(|p| cam.project(*p)).collect();
            let inside = projected.iter().filter(|p| p.is_some_and(|q| cam.in_view(q))).count();
            assert!(inside >= 8, "in view with only {inside} joints in the image");
            assert_eq!(d.observed_2d.is_some(), d.observed_3d.is_some());
            if let Some(kps) = &d.observed_2d {
                assert_eq!(kps.len(), JOINTS);
                for (kp, p) in kps.iter().zip(projected.iter()) {
                    assert!(cam.in_view([f64::from(kp.x), f64::from(kp.y)]) || kp.confidence == 0.0);
                    assert!((0.0..=1.0).contains(&kp.confidence));
                    if let (true, Some(q)) = (kp.confidence >= DROP_CONFIDENCE, p) {
                        errors.push((f64::from(kp.x) - q[0]).hypot(f64::from(kp.y) - q[1]));
                    }
                }
            }
        }
    }
    let frac = in_view as f64 / total as f64;
    assert!(frac > 0.8, "divers in view only {frac:.2} of the time");
    assert!(frac < 1.0, "divers never leave the view");
    errors.sort_by(f64::total_cmp);
    let median = errors[errors.len() / 2];
    // Jitter is a few pixels; swaps and outliers are rare.
    assert!(median > 1.5 && median < 8.0, "median keypoint error {median:.2} px");
}

#[test]
fn missed_frames_dropped_joints_and_distance_are_in_their_bands() {
    let (frames, _) = run(trials(8, 1, 1200.0));
    let (mut seen, mut missed, mut joints, mut dropped) = (0usize, 0usize, 0usize, 0usize);
    let mut depths = Vec::new();
    for f in &frames {
        let d = &f.divers[0];
        if !d.in_view {
            continue;
        }
        seen += 1;
        depths.push(mid(d.truth_camera[joint::L_HIP], d.truth_camera[joint::R_HIP]).z);
        match &d.observed_2d {
            None => missed += 1,
            Some(k) => {
                joints += k.len();
                dropped += k.iter().filter(|p| p.confidence < DROP_CONFIDENCE).count();
            }
        }
    }
    let miss = missed as f64 / seen as f64;
    assert!((0.01..=0.04).contains(&miss), "missed-frame rate {miss:.4}");
    let drop = dropped as f64 / joints as f64;
    assert!((0.02..=0.25).contains(&drop), "dropped-joint rate {drop:.4}");
    depths.sort_by(f64::total_cmp);
    let (lo, med, hi) = (depths[depths.len() / 20], depths[depths.len() / 2], depths[depths.len() * 19 / 20]);
    assert!(lo > 2.5 && (3.0..=5.0).contains(&med) && hi < 6.0, "distance {lo:.2} {med:.2} {hi:.2}");
}

/// Mean speed of the joints relative to the mid-hip, m/s, between consecutive frames.
fn relative_joint_speed(a: &SimDiverFrame, b: &SimDiverFrame, dt: f64) -> f64 {
    let ha = mid(a.truth_world[joint::L_HIP], a.truth_world[joint::R_HIP]);
    let hb = mid(b.truth_world[joint::L_HIP], b.truth_world[joint::R_HIP]);
    let mut s = 0.0;
    for j in 0..JOINTS {
        let ra = Vector3::from(a.truth_world[j]) - ha;
        let rb = Vector3::from(b.truth_world[j]) - hb;
        s += (rb - ra).norm() / dt;
    }
    s / JOINTS as f64
}

#[test]
fn stopping_cuts_limb_motion_by_a_large_factor_but_not_to_zero() {
    for seed in 0..3 {
        let cfg = SimConfig { seed, duration_s: 240.0, stop_at_s: Some(100.0), ..SimConfig::default() };
        let (frames, _) = run(cfg);
        let (mut swim, mut ns, mut still, mut nd) = (0.0, 0, 0.0, 0);
        let mut min_still = f64::MAX;
        for w in frames.windows(2) {
            let dt = (w[1].capture_ns - w[0].capture_ns) as f64 * 1e-9;
            let v = relative_joint_speed(&w[0].divers[0], &w[1].divers[0], dt);
            let t = w[0].capture_ns as f64 * 1e-9;
            if t < 100.0 {
                swim += v;
                ns += 1;
            } else if t > 103.0 {
                still += v;
                nd += 1;
                min_still = min_still.min(v);
            }
        }
        let (swim, still) = (swim / f64::from(ns), still / f64::from(nd));
        assert!(swim > 0.15, "seed {seed}: swimming limb speed {swim:.3} m/s");
        assert!(swim / still > 5.0, "seed {seed}: swim {swim:.3} vs still {still:.4} m/s");
        assert!(still > 0.002 && min_still > 0.0, "seed {seed}: the limp diver is perfectly still");
    }
}

#[test]
fn swimmers_cruise_at_diver_speeds_and_are_seen_from_all_sides() {
    let (frames, _) = run(trials(10, 1, 900.0));
    let (mut speed, mut n) = (0.0, 0);
    let mut bins = [0usize; 8];
    for w in frames.windows(2) {
        let (a, b) = (&w[0].divers[0], &w[1].divers[0]);
        let dt = (w[1].capture_ns - w[0].capture_ns) as f64 * 1e-9;
        if a.activity == "flutter_kick" && b.activity == "flutter_kick" {
            let pa = mid(a.truth_world[joint::L_HIP], a.truth_world[joint::R_HIP]);
            let pb = mid(b.truth_world[joint::L_HIP], b.truth_world[joint::R_HIP]);
            speed += (pb - pa).xy().norm() / dt;
            n += 1;
        }
        // The hip axis is horizontal in every posture: its direction in the camera's x-z
        // plane is the diver's yaw relative to the camera.
        let l = Vector3::from(a.truth_camera[joint::L_HIP]);
        let r = Vector3::from(a.truth_camera[joint::R_HIP]);
        let yaw = (l.x - r.x).atan2(l.z - r.z);
        let bin = (((yaw + std::f64::consts::PI) / std::f64::consts::TAU * 8.0) as usize).min(7);
        bins[bin] += 1;
    }
    let mean = speed / f64::from(n);
    assert!((0.18..=0.65).contains(&mean), "flutter cruising speed {mean:.3} m/s");
    let total: usize = bins.iter().sum();
    for (i, b) in bins.iter().enumerate() {
        assert!(*b as f64 / total as f64 > 0.04, "relative yaw bin {i} has {b} of {total}: {bins:?}");
    }
}

#[test]
fn new_refuses_bad_configs() {
    for cfg in [
        SimConfig { divers: 0, ..SimConfig::default() },
        SimConfig { divers: MAX_DIVERS + 1, ..SimConfig::default() },
        SimConfig { duration_s: f64::NAN, ..SimConfig::default() },
        SimConfig { fps: 0.0, ..SimConfig::default() },
    ] {
        assert!(Simulator::new(cfg).is_err());
    }
    // Eight divers and odd frame rates work.
    let cfg = SimConfig { divers: 8, fps: 7.5, duration_s: 4.0, ..SimConfig::default() };
    let (frames, profiles) = run(cfg);
    assert_eq!(profiles.len(), 8);
    assert!(frames.iter().all(|f| f.divers.len() == 8));
    let ids: Vec<u32> = frames[0].divers.iter().map(|d| d.track_id).collect();
    assert_eq!(ids, (0..8).collect::<Vec<u32>>());
}

/// FNV-1a over the frames' Debug text: the Debug of an f64 is its shortest exact form, so two
/// dives have the same fingerprint exactly when every field of every frame is bit-identical.
fn fingerprint(cfg: SimConfig) -> (usize, u64) {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    let mut n = 0;
    for frame in Simulator::new(cfg).expect("valid config") {
        for b in format!("{frame:?}").bytes() {
            h = (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3);
        }
        n += 1;
    }
    (n, h)
}

#[test]
fn default_dives_are_unchanged_since_the_config_became_a_file() {
    // Measured on the simulator before the style weights and lengths moved from constants into
    // `MotionConfig::styles` (issue 13): the built-in defaults must still give the same dives
    // bit for bit, or every figure measured on them so far would silently change.
    assert_eq!(fingerprint(SimConfig::default()), GOLDEN_DEFAULT);
    let held_out = SimConfig { seed: 900_000, divers: 3, duration_s: 180.0, ..SimConfig::default() };
    assert_eq!(fingerprint(held_out), GOLDEN_HELD_OUT_900000);
}

const GOLDEN_DEFAULT: (usize, u64) = (2980, 12_936_411_647_172_291_634);
const GOLDEN_HELD_OUT_900000: (usize, u64) = (1791, 15_085_828_624_745_514_020);

/// `scenarios/` at the repository root.
fn scenarios_dir() -> std::path::PathBuf {
    std::path::Path::new(&std::env::var_os("CARGO_MANIFEST_DIR").expect("cargo test sets CARGO_MANIFEST_DIR")).join("../../scenarios")
}

fn scenario_files() -> Vec<std::path::PathBuf> {
    let mut files: Vec<_> = std::fs::read_dir(scenarios_dir())
        .expect("scenarios/ exists")
        .map(|e| e.expect("readable entry").path())
        .filter(|p| p.extension().is_some_and(|x| x == "toml"))
        .collect();
    files.sort();
    files
}

#[test]
fn every_scenario_file_loads_validates_and_says_what_it_tests() {
    let files = scenario_files();
    assert!(files.len() >= 4, "{files:?}");
    for p in &files {
        let f = ScenarioFile::load(p).unwrap_or_else(|e| panic!("{e}"));
        let text = std::fs::read_to_string(p).expect("readable");
        assert!(text.starts_with("# "), "{}: starts with a comment saying what it tests", p.display());
        assert!(text.contains("SYNTHETIC"), "{}: says its data is synthetic", p.display());
        assert!(f.eval.is_some(), "{}: has an [eval] table", p.display());
        // A short dive of it runs.
        let cfg = SimConfig { duration_s: 5.0, stop_at_s: None, ..f.sim };
        assert!(Simulator::new(cfg).expect("valid").count() >= 45, "{}", p.display());
    }
}

#[test]
fn the_held_out_scenario_is_evals_default_set() {
    let f = ScenarioFile::load(&scenarios_dir().join("held-out.toml")).expect("loads");
    let expected = SimConfig { seed: 900_000, divers: 3, duration_s: 180.0, scenario: Scenario::Dive, ..SimConfig::default() };
    assert_eq!(f.sim, expected);
    assert_eq!(f.seeds(), 900_000..900_050);
    assert_eq!(f.name, "held-out");
}

/// Longest run (seconds) of `activity` over every diver of the dive.
fn longest_run_s(cfg: SimConfig, activity: &str) -> f64 {
    let mut start: Vec<Option<i64>> = vec![None; cfg.divers];
    let mut best = 0i64;
    for f in Simulator::new(cfg).expect("valid") {
        for d in &f.divers {
            let k = d.track_id as usize;
            if d.activity == activity {
                let s = *start[k].get_or_insert(f.capture_ns);
                best = best.max(f.capture_ns - s);
            } else {
                start[k] = None;
            }
        }
    }
    best as f64 * 1e-9
}

#[test]
fn hard_case_scenarios_contain_their_hard_case() {
    // Each file's comment promises a behaviour the default dive does not have; the first dive
    // of each must show it (and the default dive must not, or the file tests nothing new).
    let cases = [("long-glides.toml", "glide", 8.0), ("hovering.toml", "hover", 10.0), ("pauses-near-threshold.toml", "pause", 3.0)];
    for (file, activity, at_least_s) in cases {
        let f = ScenarioFile::load(&scenarios_dir().join(file)).expect("loads");
        let run = longest_run_s(f.sim.clone(), activity);
        assert!(run >= at_least_s, "{file}: longest {activity} {run:.1} s");
        let default = SimConfig { seed: f.sim.seed, divers: f.sim.divers, duration_s: f.sim.duration_s, ..SimConfig::default() };
        let default = longest_run_s(default, activity);
        assert!(run > default, "{file}: {activity} {run:.1} s, default dive {default:.1} s");
    }
    // The slow sinker: diver 0 after its stop sinks, slowly.
    let f = ScenarioFile::load(&scenarios_dir().join("slow-sinking.toml")).expect("loads");
    let sim = Simulator::new(f.sim).expect("valid");
    let stop = sim.divers()[0].stop_ns[0];
    // From 10 to 30 s after the stop: the sink speed reached, the bottom not yet.
    let hip_z: Vec<(i64, f64)> = sim
        .filter(|fr| fr.capture_ns > stop + 10_000_000_000 && fr.capture_ns < stop + 30_000_000_000)
        .map(|fr| {
            let j = fr.divers[0].truth_world;
            (fr.capture_ns, mid(j[joint::L_HIP], j[joint::R_HIP]).z)
        })
        .collect();
    let (Some(&first), Some(&last)) = (hip_z.first(), hip_z.last()) else {
        panic!("no frames 10-30 s after the stop at {stop} ns");
    };
    let vz = (last.1 - first.1) / ((last.0 - first.0) as f64 * 1e-9);
    assert!((-0.08..-0.01).contains(&vz), "sinks at {vz:.3} m/s");

    // The close station: the divers in view are nearer the camera than in the default dive.
    let f = ScenarioFile::load(&scenarios_dir().join("close-station.toml")).expect("loads");
    let median_range = |cfg: SimConfig| {
        let (frames, _) = run(cfg);
        let mut r: Vec<f64> = frames
            .iter()
            .flat_map(|f| f.divers.iter())
            .filter(|d| d.in_view)
            .map(|d| mid(d.truth_camera[joint::L_HIP], d.truth_camera[joint::R_HIP]).norm())
            .collect();
        r.sort_by(f64::total_cmp);
        r[r.len() / 2]
    };
    let close = median_range(f.sim.clone());
    let default = median_range(SimConfig { seed: f.sim.seed, divers: f.sim.divers, duration_s: f.sim.duration_s, ..SimConfig::default() });
    assert!(close < 0.8 * default, "close-station.toml: median range {close:.2} m, default dive {default:.2} m");
}
