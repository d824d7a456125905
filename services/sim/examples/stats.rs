use diverwatch_sim::*;
use nalgebra::{Matrix3, Vector3, Rotation3};

fn auc(pos: &[f64], neg: &[f64]) -> f64 {
    let mut c = 0.0;
    for p in pos { for n in neg { if p > n { c += 1.0 } else if p == n { c += 0.5 } } }
    c / (pos.len() * neg.len()) as f64
}

fn main() {
    let t0 = std::time::Instant::now();
    let cfg = SimConfig { seed: 1, divers: 2, duration_s: 1800.0, scenario: Scenario::Trials, ..SimConfig::default() };
    let sim = Simulator::new(cfg).unwrap();
    let frames: Vec<_> = sim.collect();
    eprintln!("{} frames in {:?}", frames.len(), t0.elapsed());
    for k in 0..2 {
        // interpolate observed_3d onto each frame (hold-free linear interpolation per joint)
        let n = frames.len();
        let mut filled = vec![[[0.0;3];12]; n];
        let mut gap = vec![0usize; n];
        let (mut inv_s, mut inv_n, mut tot_s, mut tot_n) = (0, 0, 0, 0);
        for f in &frames { let d = &f.divers[k]; if d.swimming { tot_s += 1; if d.observed_3d.is_some() { inv_s += 1 } } else { tot_n += 1; if d.observed_3d.is_some() { inv_n += 1 } } }
        eprintln!("observed fraction swim {:.3} still {:.3}", inv_s as f64 / tot_s as f64, inv_n as f64 / tot_n as f64);
        let mut idx = vec![];
        for j in 0..12 {
            let ok: Vec<usize> = (0..n).filter(|i| frames[*i].divers[k].observed_3d.is_some()).collect();
            if j == 0 { idx = ok.clone(); }
            for w in ok.windows(2) {
                let (a, b) = (w[0], w[1]);
                let pa = frames[a].divers[k].observed_3d.as_ref().unwrap().0[j];
                let pb = frames[b].divers[k].observed_3d.as_ref().unwrap().0[j];
                for i in a..=b { let s = (i - a) as f64 / (b - a) as f64; gap[i] = gap[i].max(b - a);
                    for d in 0..3 { filled[i][j][d] = pa[d] + (pb[d]-pa[d])*s; } }
            }
        }
        let mut trans_pos = vec![]; let mut trans_neg = vec![]; let mut rot_pos = vec![]; let mut rot_neg = vec![];
        let mut truth_rot_pos = vec![]; let mut tt_pos = vec![]; let mut tt_neg = vec![]; let mut truth_rot_neg = vec![];
        let dt = 0.1;
        let rot_of = |p: &[[f64;3];12]| {
            let v = |j: usize| Vector3::from(p[j]);
            let x = (v(0) - v(1)).normalize();
            let up = (v(0)+v(1))/2.0 - (v(6)+v(7))/2.0;
            let z = (up - x * x.dot(&up)).normalize();
            let y = z.cross(&x);
            Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]))
        };
        let mut i = idx[0] + 1;
        while i + 52 < *idx.last().unwrap() {
            let labels: Vec<bool> = (i..i+52).map(|t| frames[t].divers[k].swimming).collect();
            if labels.iter().all(|l| *l == labels[0]) && (i..i+52).all(|t| gap[t] <= 3) {
                let (mut tr, mut ro, mut tro, mut ttr) = (0.0, 0.0, 0.0, 0.0);
                for t in i+1..i+51 {
                    for j in 1..12 { for d in 0..3 {
                        let f = |u: usize| filled[u][j][d] - filled[u][6][d];
                        let a = (f(t+1) - 2.0*f(t) + f(t-1))/(dt*dt); tr += a*a;
                        let g = |u: usize| frames[u].divers[k].truth_camera[j][d] - frames[u].divers[k].truth_camera[6][d];
                        let a = (g(t+1) - 2.0*g(t) + g(t-1))/(dt*dt); ttr += a*a; } }
                    let (r0, r1, r2) = (rot_of(&filled[t-1]), rot_of(&filled[t]), rot_of(&filled[t+1]));
                    let w1 = (r0.inverse()*r1).scaled_axis(); let w2 = (r1.inverse()*r2).scaled_axis();
                    ro += ((w2 - w1)/(dt*dt)).norm_squared();
                    let tw = |u: usize| frames[u].divers[k].truth_camera;
                    let (q0, q1, q2) = (rot_of(&tw(t-1)), rot_of(&tw(t)), rot_of(&tw(t+1)));
                    let w1 = (q0.inverse()*q1).scaled_axis(); let w2 = (q1.inverse()*q2).scaled_axis();
                    tro += ((w2 - w1)/(dt*dt)).norm_squared();
                }
                if labels[0] { trans_pos.push(tr); rot_pos.push(ro); truth_rot_pos.push(tro); tt_pos.push(ttr) } else { trans_neg.push(tr); rot_neg.push(ro); truth_rot_neg.push(tro); tt_neg.push(ttr) }
            }
            i += 10;
        }
        let med = |v: &mut Vec<f64>| { v.sort_by(f64::total_cmp); v[v.len()/2].sqrt()/50f64.sqrt() };
        eprintln!("diver {k}: windows swim {} still {}; AUC energy trans {:.3} rot {:.3} truth-rot {:.3}", trans_pos.len(), trans_neg.len(),
            auc(&trans_pos, &trans_neg), auc(&rot_pos, &rot_neg), auc(&truth_rot_pos, &truth_rot_neg));
        let med = |v: &mut Vec<f64>| { v.sort_by(f64::total_cmp); v[v.len()/2].sqrt()/50f64.sqrt() };
        eprintln!("  truth trans AUC {:.3}; median truth rms trans swim {:.2} still {:.2} rot swim {:.2} still {:.2}", auc(&tt_pos, &tt_neg), med(&mut tt_pos.clone()), med(&mut tt_neg.clone()), med(&mut truth_rot_pos.clone()), med(&mut truth_rot_neg.clone()));
        eprintln!("  median rms trans swim {:.2} still {:.2}; rot swim {:.2} still {:.2}", med(&mut trans_pos), med(&mut trans_neg), med(&mut rot_pos), med(&mut rot_neg));
    }
    // long dive perf
    let t0 = std::time::Instant::now();
    let cfg = SimConfig { seed: 2, divers: 8, duration_s: 1800.0, scenario: Scenario::Dive, ..SimConfig::default() };
    let n = Simulator::new(cfg).unwrap().count();
    eprintln!("8 divers x 30 min: {n} frames in {:?}", t0.elapsed());
}
