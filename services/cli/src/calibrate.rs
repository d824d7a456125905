//! `diverwatch calibrate`: fits a trained classifier's probability calibration on the
//! validation divers of its own training split, writes it into the model card (the served
//! probabilities become the calibrated ones) and draws the reliability diagram beside it.

use anyhow::{Context, Result, bail};
use clap::Args;
use diverwatch_models::calibration::{self, Calibration, ReliabilityBin};
use plotters::prelude::*;
use std::path::PathBuf;

/// File name of the reliability diagram inside the model directory.
pub const RELIABILITY_PNG: &str = "reliability.png";

#[derive(Debug, Clone, Args)]
pub struct CalibrateArgs {
    /// Model directory written by `diverwatch train`; its card gets the calibration.
    #[arg(long)]
    pub model: PathBuf,
    /// The dataset files the model was trained on: the validation divers are taken from them
    /// with the card's split seed, so the calibration never sees a training diver.
    #[arg(long, required = true, num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// Fraction of the divers that was held out for validation (as given to `train`).
    #[arg(long, default_value_t = 0.2)]
    pub validation: f64,
}

pub fn run(args: CalibrateArgs) -> Result<()> {
    let mut model = crate::zoo::load_model(&args.model)?;
    if model.members() > 1 {
        bail!("--model {} is an ensemble: calibrate each of its members (the ensemble serves their calibrated probabilities)", args.model.display());
    }
    let mut card = model.card.clone();
    let prepared = crate::train::prepare(&args.data, card.layout, args.validation, 0.0, card.training.split_seed())?;
    if prepared.norm != card.normalization || prepared.train.len() != card.training.train_windows {
        bail!(
            "--data does not reproduce the model's training split ({} training windows, the card says {}; or other normalisation statistics): give the dataset and --validation it was trained with",
            prepared.train.len(),
            card.training.train_windows
        );
    }
    let mut probs = Vec::with_capacity(prepared.validation.len());
    for i in 0..prepared.validation.len() {
        // The validation windows are normalised already: the raw classifier, no calibration.
        probs.push(model.classifier.predict_proba(prepared.validation.window(i))?);
    }
    let Some(c) = calibration::calibrate(&probs, &prepared.validation.labels) else {
        bail!("the split left no validation windows to calibrate on");
    };
    let png = args.model.join(RELIABILITY_PNG);
    draw(&c, &card.model, &png)?;
    println!(
        "{}: temperature {:.3} on {} validation windows; expected calibration error {:.4} -> {:.4}, NLL {:.4} -> {:.4}\nreliability diagram {}",
        card.model,
        c.temperature,
        c.windows,
        c.ece_before,
        c.ece_after,
        c.nll_before,
        c.nll_after,
        png.display()
    );
    card.calibration = Some(c);
    card.save(&args.model)?;
    println!("calibration written to {}", args.model.join(diverwatch_models::card::CARD_FILE).display());
    Ok(())
}

/// The reliability diagram: observed fraction not swimming against predicted p(not swimming),
/// before and after, with the diagonal of perfect calibration.
fn draw(c: &Calibration, model: &str, path: &std::path::Path) -> Result<()> {
    crate::shared::register_font()?;
    let root = BitMapBackend::new(path, (640, 560)).into_drawing_area();
    root.fill(&WHITE).context("drawing the reliability diagram")?;
    let mut chart = ChartBuilder::on(&root)
        .caption(format!("{model}: reliability on {} validation windows (SYNTHETIC)", c.windows), ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(50)
        .build_cartesian_2d(0f64..1f64, 0f64..1f64)
        .context("drawing the reliability diagram")?;
    chart.configure_mesh().x_desc("predicted p(not swimming)").y_desc("observed fraction not swimming").draw().context("drawing the reliability diagram")?;
    chart.draw_series(LineSeries::new([(0.0, 0.0), (1.0, 1.0)], BLACK.mix(0.4))).context("drawing the reliability diagram")?;
    let points = |bins: &[ReliabilityBin]| -> Vec<(f64, f64)> { bins.iter().filter_map(|b| Some((b.mean_p?, b.observed?))).collect() };
    for (bins, color, label) in [
        (&c.reliability_before, RED, format!("raw (ECE {:.3})", c.ece_before)),
        (&c.reliability_after, BLUE, format!("temperature {:.2} (ECE {:.3})", c.temperature, c.ece_after)),
    ] {
        let pts = points(bins);
        chart
            .draw_series(LineSeries::new(pts.clone(), color.stroke_width(2)))
            .context("drawing the reliability diagram")?
            .label(label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 20, y)], color.stroke_width(2)));
        chart.draw_series(pts.into_iter().map(|p| Circle::new(p, 4, color.filled()))).context("drawing the reliability diagram")?;
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.8))
        .border_style(BLACK)
        .draw()
        .context("drawing the reliability diagram")?;
    root.present().with_context(|| format!("cannot write {}", path.display()))?;
    Ok(())
}
