//! Swimming styles as joint-angle generators, and the limp rest pose of a diver who stopped.
//!
//! A style is a function of a continuous stroke phase (cycles) plus a few slowly varying
//! modulations; it returns the joint angles, a small body-orientation oscillation and the
//! forward speed it produces. Angles are in degrees here and stored in radians.

use std::f64::consts::TAU;

use rand_chacha::ChaCha8Rng;

use crate::body::{Angles, ang};
use crate::config::{MotionConfig, StyleConfig, StylesConfig};
use crate::rng::{normal, uniform, unit, weighted_index};

/// What a conscious diver is doing in one segment.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Style {
    /// Alternating leg kicks, 0.5-1 Hz.
    Flutter,
    /// A frog kick every 2-4 s with a glide between.
    Frog,
    /// Hovering while sculling with the hands.
    Scull,
    /// Hard negative: hovering with tiny fin corrections every few seconds.
    Hover,
    /// Hard negative: hovering, the body pivoting gently on the fins with each breath.
    FinPivot,
    /// Hard negative: a slow prone glide with almost no limb motion.
    Glide,
    /// Hard negative: a pause between kicks, limbs held.
    Pause,
}

/// Active styles, in the order their weights are drawn from (changing it changes every dive).
const ACTIVE: [Style; 3] = [Style::Flutter, Style::Frog, Style::Scull];

/// Hard negatives, likewise in their drawing order.
const HARD_NEGATIVE: [Style; 4] = [Style::Glide, Style::Hover, Style::Pause, Style::FinPivot];

impl Style {
    /// Label string (`GroundTruthLabel::activity`).
    pub fn activity(self) -> &'static str {
        match self {
            Style::Flutter => "flutter_kick",
            Style::Frog => "frog_kick",
            Style::Scull => "scull",
            Style::Hover => "hover",
            Style::FinPivot => "fin_pivot",
            Style::Glide => "glide",
            Style::Pause => "pause",
        }
    }

    /// This style's entry in the configuration.
    fn config(self, s: &StylesConfig) -> &StyleConfig {
        match self {
            Style::Flutter => &s.flutter_kick,
            Style::Frog => &s.frog_kick,
            Style::Scull => &s.scull,
            Style::Hover => &s.hover,
            Style::FinPivot => &s.fin_pivot,
            Style::Glide => &s.glide,
            Style::Pause => &s.pause,
        }
    }

    /// Segment length range, seconds.
    pub fn duration_range_s(self, s: &StylesConfig) -> (f64, f64) {
        self.config(s).duration_s
    }

    /// Draws a style: a hard negative with probability `m.hard_negative_fraction`, then one of
    /// its group by the configured weights.
    pub fn sample(rng: &mut ChaCha8Rng, m: &MotionConfig) -> Style {
        let table: &[Style] = if unit(rng) < m.hard_negative_fraction { &HARD_NEGATIVE } else { &ACTIVE };
        let weights: Vec<f64> = table.iter().map(|st| st.config(&m.styles).weight).collect();
        table[weighted_index(rng, &weights)]
    }

    /// Time constant with which the forward speed follows this style's target, seconds. A
    /// glide coasts (slow decay), a kick accelerates quickly.
    pub fn speed_tau_s(self) -> f64 {
        match self {
            Style::Flutter | Style::Frog => 1.0,
            Style::Glide => 3.0,
            Style::Scull | Style::Hover | Style::FinPivot | Style::Pause => 1.5,
        }
    }

    /// How much the diver turns (fraction of the normal turn rate): hovering divers turn slowly.
    pub fn turn_factor(self) -> f64 {
        match self {
            Style::Flutter | Style::Frog | Style::Glide => 1.0,
            Style::Scull | Style::Pause => 0.5,
            Style::Hover | Style::FinPivot => 0.3,
        }
    }
}

/// Per-diver preferences around which each segment's parameters vary.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Preferences {
    pub kick_hz: f64,
    pub hip_swing_deg: f64,
    pub knee_bend_deg: f64,
    pub speed_mps: f64,
    pub frog_period_s: f64,
    pub scull_hz: f64,
    /// Arm carriage while kicking: shoulder flexion, abduction, elbow (degrees).
    pub arm_pose_deg: [f64; 3],
}

impl Preferences {
    /// Draws a diver's preferences from the configured ranges.
    pub fn sample(rng: &mut ChaCha8Rng, m: &MotionConfig) -> Self {
        Preferences {
            kick_hz: uniform(rng, m.flutter_hz),
            hip_swing_deg: uniform(rng, m.hip_swing_deg),
            knee_bend_deg: uniform(rng, m.knee_bend_deg),
            speed_mps: uniform(rng, m.speed_range_mps),
            frog_period_s: uniform(rng, m.frog_period_s),
            scull_hz: uniform(rng, m.scull_hz),
            // Hands clasped under the chest or along the body; divers differ.
            arm_pose_deg: [uniform(rng, (10.0, 50.0)), uniform(rng, (5.0, 25.0)), uniform(rng, (40.0, 100.0))],
        }
    }
}

/// Parameters of one segment of one style.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct StyleParams {
    /// Stroke frequency, Hz (kick cycle, sculling, or 1 / frog period).
    pub freq_hz: f64,
    /// Flutter hip swing peak to peak, degrees.
    pub hip_swing_deg: f64,
    /// Knee bend range, degrees.
    pub knee_bend_deg: f64,
    /// Target forward speed, m/s.
    pub speed_mps: f64,
    /// Arm carriage (shoulder flexion, abduction, elbow), degrees.
    pub arm_pose_deg: [f64; 3],
    /// Legs' resting posture for hovering styles (hip flexion, knee), degrees.
    pub hover_legs_deg: [f64; 2],
    /// Interval between fin corrections (hover), seconds.
    pub correction_s: (f64, f64),
    /// Body roll amplitude accompanying the stroke, degrees.
    pub roll_deg: f64,
}

/// Clamps `v` into a (validated) range.
fn clamp_to(v: f64, r: (f64, f64)) -> f64 {
    v.clamp(r.0, r.1)
}

impl StyleParams {
    /// Parameters for a new segment: the diver's preference times a per-segment factor, kept
    /// inside the configured ranges (so that frequency and amplitude vary over the dive).
    pub fn sample(rng: &mut ChaCha8Rng, style: Style, pref: &Preferences, m: &MotionConfig) -> Self {
        let f = |rng: &mut ChaCha8Rng| uniform(rng, (0.85, 1.15));
        let freq_hz = match style {
            Style::Flutter => clamp_to(pref.kick_hz * f(rng), m.flutter_hz),
            Style::Frog => 1.0 / clamp_to(pref.frog_period_s * f(rng), m.frog_period_s),
            Style::Scull => clamp_to(pref.scull_hz * f(rng), m.scull_hz),
            _ => pref.kick_hz * f(rng),
        };
        let speed_mps = match style {
            Style::Flutter | Style::Frog => clamp_to(pref.speed_mps * f(rng), m.speed_range_mps),
            Style::Glide => uniform(rng, (0.08, 0.2)),
            Style::Scull => uniform(rng, (0.02, 0.08)),
            Style::Hover | Style::FinPivot => uniform(rng, (0.0, 0.04)),
            Style::Pause => 0.0,
        };
        let mut arm = pref.arm_pose_deg;
        for a in arm.iter_mut() {
            *a += 5.0 * normal(rng);
        }
        StyleParams {
            freq_hz,
            hip_swing_deg: clamp_to(pref.hip_swing_deg * f(rng), m.hip_swing_deg),
            knee_bend_deg: clamp_to(pref.knee_bend_deg * f(rng), m.knee_bend_deg),
            speed_mps,
            arm_pose_deg: arm,
            // Hovering trim: thighs in line or slightly back, knees bent ~90 (fins up).
            hover_legs_deg: [uniform(rng, (-20.0, 0.0)), uniform(rng, (60.0, 100.0))],
            correction_s: m.hover_correction_s,
            roll_deg: uniform(rng, (0.5, 2.5)),
        }
    }
}

/// The slowly varying inputs of a style at one instant.
#[derive(Debug, Clone, Copy)]
pub(crate) struct StyleInput {
    /// Stroke phase in cycles (continuous, frequency-modulated).
    pub cycles: f64,
    /// Amplitude modulation factor around 1.
    pub amp: f64,
    /// Breathing phase in cycles.
    pub breath_cycles: f64,
    /// Envelope of the current fin correction, 0..1 (hover styles).
    pub correction: f64,
    /// Which leg leads the current fin correction (+1 left, -1 right).
    pub correction_side: f64,
}

/// What a style produces at one instant.
#[derive(Debug, Clone, Copy)]
pub(crate) struct StyleOutput {
    /// Joint angles.
    pub angles: Angles,
    /// Body orientation oscillation about the body axes (anterior, left, head), radians.
    pub body_osc: [f64; 3],
    /// Forward speed the stroke drives toward, m/s.
    pub speed_mps: f64,
    /// Extra vertical offset (fin pivot), metres.
    pub heave_m: f64,
}

/// The limb posture of a style with its oscillation removed: where the limbs go "on average".
pub(crate) fn mean_angles(style: Style, p: &StyleParams) -> Angles {
    let mut q = Angles::zero();
    let [sf, sa, el] = p.arm_pose_deg;
    q.set_both_deg(ang::SH_FLEX, sf);
    q.set_both_deg(ang::SH_ABD, sa);
    q.set_both_deg(ang::ELBOW, el);
    match style {
        Style::Flutter => {
            // Slight hip extension and some knee bend keep the fins high (trim).
            q.set_both_deg(ang::HIP_FLEX, -5.0);
            q.set_both_deg(ang::HIP_ABD, 5.0);
            q.set_both_deg(ang::KNEE, 10.0 + p.knee_bend_deg / 2.0);
        }
        Style::Frog | Style::Glide => {
            q.set_both_deg(ang::HIP_FLEX, 0.0);
            q.set_both_deg(ang::HIP_ABD, 6.0);
            q.set_both_deg(ang::KNEE, 15.0);
        }
        Style::Scull | Style::Hover | Style::FinPivot => {
            q.set_both_deg(ang::HIP_FLEX, p.hover_legs_deg[0]);
            q.set_both_deg(ang::HIP_ABD, 15.0);
            q.set_both_deg(ang::KNEE, p.hover_legs_deg[1]);
            if style == Style::Scull {
                // Forearms out in front, palms working the water.
                q.set_both_deg(ang::SH_FLEX, 45.0);
                q.set_both_deg(ang::SH_ABD, 30.0);
                q.set_both_deg(ang::ELBOW, 60.0);
            }
        }
        Style::Pause => {
            q.set_both_deg(ang::HIP_FLEX, 0.0);
            q.set_both_deg(ang::HIP_ABD, 8.0);
            q.set_both_deg(ang::KNEE, 30.0);
        }
    }
    q
}

/// Evaluates a style.
pub(crate) fn evaluate(style: Style, p: &StyleParams, input: &StyleInput) -> StyleOutput {
    let mut q = mean_angles(style, p);
    let phi = TAU * input.cycles;
    let amp = input.amp.max(0.0);
    let mut body_osc = [0.0; 3];
    let mut speed = p.speed_mps;
    let mut heave = 0.0;
    let rad = f64::to_radians;
    match style {
        Style::Flutter => {
            let h = p.hip_swing_deg / 2.0 * amp;
            let k = p.knee_bend_deg / 2.0 * amp;
            let hip0 = q.0[ang::HIP_FLEX];
            let knee0 = 10.0_f64.to_radians();
            // Legs in antiphase; the knee bends ahead of the hip's down-kick (phase lead).
            q.0[ang::HIP_FLEX] = hip0 + rad(h * phi.sin());
            q.0[ang::HIP_FLEX + ang::SIDE] = hip0 - rad(h * phi.sin());
            q.0[ang::KNEE] = knee0 + rad(k * (1.0 + (phi + 1.0).sin()));
            q.0[ang::KNEE + ang::SIDE] = knee0 + rad(k * (1.0 - (phi + 1.0).sin()));
            // The trunk counter-rotates a little against the legs.
            q.0[ang::SPINE_TWIST] = rad(1.5 * amp * phi.sin());
            q.0[ang::SPINE_LAT] = rad(1.0 * amp * (phi + 0.5).sin());
            body_osc = [rad(1.0 * amp * phi.sin()), rad(0.7 * amp * (2.0 * phi).sin()), rad(p.roll_deg * amp * phi.sin())];
            speed *= 1.0 + 0.08 * (2.0 * phi).sin();
        }
        Style::Frog => {
            // One kick per cycle: recovery (knees up and out), thrust (sweep together), glide.
            let c = input.cycles.rem_euclid(1.0);
            let bend = 70.0 + 30.0 * amp.min(1.5);
            let (knee, abd, flex) = if c < 0.3 {
                let s = smooth(c / 0.3);
                (15.0 + (bend - 15.0) * s, 6.0 + 29.0 * s, 15.0 * s)
            } else if c < 0.45 {
                let s = smooth((c - 0.3) / 0.15);
                (bend + (12.0 - bend) * s, 35.0 - 31.0 * s, 15.0 - 17.0 * s)
            } else {
                let s = smooth((c - 0.45) / 0.55);
                (12.0 + 3.0 * s, 4.0 + 2.0 * s, -2.0 + 2.0 * s)
            };
            q.set_both_deg(ang::KNEE, knee);
            q.set_both_deg(ang::HIP_ABD, abd);
            q.set_both_deg(ang::HIP_FLEX, flex);
            // Speed surges after the thrust and decays through the glide.
            let since_thrust_s = (c - 0.42).rem_euclid(1.0) / p.freq_hz.max(1e-6);
            let surge = (-since_thrust_s / 1.2).exp();
            speed *= 0.45 + 1.3 * surge;
            body_osc = [0.0, rad(2.5 * amp * (phi - 2.0).sin()), 0.0];
        }
        Style::Scull => {
            // Figure-of-eight of the forearms: elbow and shoulder abduction in quadrature.
            let e = 15.0 * amp;
            let a = 10.0 * amp;
            q.0[ang::ELBOW] += rad(e * phi.sin());
            q.0[ang::ELBOW + ang::SIDE] += rad(e * phi.sin());
            q.0[ang::SH_ABD] += rad(a * phi.cos());
            q.0[ang::SH_ABD + ang::SIDE] += rad(a * phi.cos());
            body_osc = [0.0, 0.0, rad(0.8 * amp * phi.sin())];
        }
        Style::Hover | Style::FinPivot => {
            // A small fin correction: one leg leads, both knees flick.
            let c = input.correction;
            let lead = input.correction_side;
            q.0[ang::KNEE] -= rad(18.0 * c * (1.0 + 0.4 * lead) * amp);
            q.0[ang::KNEE + ang::SIDE] -= rad(18.0 * c * (1.0 - 0.4 * lead) * amp);
            q.0[ang::HIP_FLEX] += rad(6.0 * c * lead * amp);
            q.0[ang::HIP_FLEX + ang::SIDE] -= rad(6.0 * c * lead * amp);
            let breath = (TAU * input.breath_cycles).sin();
            if style == Style::FinPivot {
                // The body rocks on the fin tips as the lungs fill and empty.
                body_osc = [0.0, rad(4.0 * breath), 0.0];
                heave = 0.05 * breath;
            } else {
                body_osc = [0.0, rad(1.5 * c), 0.0];
            }
        }
        Style::Glide | Style::Pause => {}
    }
    StyleOutput { angles: q, body_osc, speed_mps: speed, heave_m: heave }
}

/// Cubic ease (see [`crate::rng::smoothstep`]).
fn smooth(u: f64) -> f64 {
    crate::rng::smoothstep(u)
}

/// A limp diver's rest pose: hips and knees partly flexed, arms floating forward and out, the
/// back rounded; a little asymmetric, drawn fresh for every stop.
pub(crate) fn rest_pose(rng: &mut ChaCha8Rng) -> Angles {
    let mut q = Angles::zero();
    let mut lr = |q: &mut Angles, which: usize, range: (f64, f64)| {
        let base = uniform(rng, range);
        q.set_lr_deg(which, base + 4.0 * normal(rng), base + 4.0 * normal(rng));
    };
    lr(&mut q, ang::HIP_FLEX, (15.0, 35.0));
    lr(&mut q, ang::HIP_ABD, (5.0, 20.0));
    lr(&mut q, ang::KNEE, (20.0, 50.0));
    lr(&mut q, ang::SH_FLEX, (20.0, 60.0));
    lr(&mut q, ang::SH_ABD, (10.0, 35.0));
    lr(&mut q, ang::ELBOW, (20.0, 50.0));
    q.0[ang::SPINE_FLEX] = uniform(rng, (5.0, 20.0)).to_radians();
    q.0[ang::SPINE_LAT] = (3.0 * normal(rng)).to_radians();
    q.0[ang::SPINE_TWIST] = (3.0 * normal(rng)).to_radians();
    q
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::stream_rng;

    fn input(cycles: f64) -> StyleInput {
        StyleInput { cycles, amp: 1.0, breath_cycles: 0.0, correction: 0.0, correction_side: 1.0 }
    }

    #[test]
    fn flutter_swings_the_hips_by_the_requested_amount() {
        let mut rng = stream_rng(1, 1);
        let m = MotionConfig::default();
        let pref = Preferences::sample(&mut rng, &m);
        let p = StyleParams::sample(&mut rng, Style::Flutter, &pref, &m);
        let (mut lo, mut hi) = (f64::MAX, f64::MIN);
        let (mut klo, mut khi) = (f64::MAX, f64::MIN);
        for i in 0..1000 {
            let out = evaluate(Style::Flutter, &p, &input(f64::from(i) / 1000.0));
            lo = lo.min(out.angles.0[ang::HIP_FLEX]);
            hi = hi.max(out.angles.0[ang::HIP_FLEX]);
            klo = klo.min(out.angles.0[ang::KNEE]);
            khi = khi.max(out.angles.0[ang::KNEE]);
        }
        let swing = (hi - lo).to_degrees();
        assert!((swing - p.hip_swing_deg).abs() < 0.1, "{swing} vs {}", p.hip_swing_deg);
        assert!((15.0..=30.0).contains(&p.hip_swing_deg));
        let bend = (khi - klo).to_degrees();
        assert!((bend - p.knee_bend_deg).abs() < 0.2 && (20.0..=60.0).contains(&p.knee_bend_deg));
    }

    #[test]
    fn style_sampling_respects_hard_negative_fraction() {
        let mut rng = stream_rng(2, 2);
        let n = 5000;
        let hard = (0..n)
            .filter(|_| matches!(Style::sample(&mut rng, &MotionConfig::default()), Style::Glide | Style::Hover | Style::Pause | Style::FinPivot))
            .count();
        let frac = hard as f64 / f64::from(n);
        assert!((frac - 0.35).abs() < 0.03, "{frac}");
    }

    #[test]
    fn frog_kick_is_periodic_and_surges() {
        let mut rng = stream_rng(3, 3);
        let m = MotionConfig::default();
        let pref = Preferences::sample(&mut rng, &m);
        let p = StyleParams::sample(&mut rng, Style::Frog, &pref, &m);
        let a = evaluate(Style::Frog, &p, &input(0.2));
        let b = evaluate(Style::Frog, &p, &input(1.2));
        for (x, y) in a.angles.0.iter().zip(b.angles.0.iter()) {
            assert!((x - y).abs() < 1e-12);
        }
        let thrust = evaluate(Style::Frog, &p, &input(0.46));
        let late = evaluate(Style::Frog, &p, &input(0.95));
        assert!(thrust.speed_mps > late.speed_mps);
    }
}
