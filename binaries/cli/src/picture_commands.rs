//! `report` and `plot`: pictures of a trained model (the HSI2020 paper's Figs. 4-7) and of a
//! session recording. Each figure is written as SVG and PNG beside one `index.html` that shows
//! them with their numbers, which also go into `report.json` / `plot.json` for scripts.
//!
//! The numbers come from the code that makes them elsewhere, so a picture never disagrees
//! with the command it illustrates: the predictions from the predictors `dressflow infer`
//! uses, the latent trajectory from the latent sampler operator itself (driven offline), the
//! preprocessing from the `signal` crate as training applies it, the ARD split from
//! `factorize_space` as `dressflow model show` prints it.
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{anyhow, bail, ensure, Context as _, Result};

use crate::model_commands::{average, predict_tilt};
use clap::Args;
use figures::{
    Axes, BarChart, BarSeries, Figure, Heat, LatentMap, Limit, LineChart, Panel, Rgb, Series,
    Timeline, TimelineRow, Written, PALETTE,
};
use graph::{Graph, NodeSpec};
use mrd::cross_view::{factorize_space, CrossView, ARD_THRESHOLD};
use mrd::data::{load_demonstration, Demonstration};
use mrd::file::Header;
use mrd::matrix::Matrix;
use mrd::model::Mrd;
use mrd::posterior::Posterior;
use msg::{Body, PredictionMethod, SafetyReason, TrajectoryPhase, JOINT_NAMES};
use operator::{Operator, OperatorKind, Port};
use record::{RecordedMessage, RecordingReader};
use serde_json::{json, Value};

#[derive(Args)]
pub struct ReportArgs {
    /// Model file written by `dressflow train`.
    pub model: PathBuf,
    /// A demonstration's joint-angle CSV (HSI2020 layout); give a --whill for each.
    #[arg(long)]
    pub joints: Vec<PathBuf>,
    /// The WHILL movement CSV of the demonstration whose --joints comes at the same place.
    #[arg(long)]
    pub whill: Vec<PathBuf>,
    /// Directory for the figures, index.html and report.json (created if missing).
    #[arg(short, long)]
    pub output: PathBuf,
    /// Threshold on max-normalised ARD weights for the shared/private split.
    #[arg(long, default_value_t = ARD_THRESHOLD)]
    pub threshold: f64,
}

#[derive(Args)]
pub struct PlotArgs {
    /// A session recording (what `dressflow launch` leaves in the recorder's `dir`).
    pub recording: PathBuf,
    /// Directory for the figures, index.html and plot.json (created if missing).
    #[arg(short, long)]
    pub output: PathBuf,
}

/// A line-chart panel's pixels, and a timeline's.
const WIDE: (u32, u32) = (1100, 440);
/// The latent map is square-ish: both axes are latent dims.
const LATENT: (u32, u32) = (1100, 800);
const BARS: (u32, u32) = (760, 440);
/// Figures draw at most this many points per series; the numbers use every sample.
const MAX_POINTS: usize = 1500;
/// Cells per side of Fig. 6's variance map.
const GRID: usize = 60;

// ---------------------------------------------------------------------------------------
// dressflow report

/// The ways Fig. 7 predicts the tilt: the two of `dressflow infer`, and straight from the
/// latent trajectory without the joints (the paper's "latent space" comparison).
#[derive(Clone, Copy, Debug, PartialEq)]
enum Method {
    Paper,
    Nn,
    Latent,
}

const METHODS: [Method; 3] = [Method::Paper, Method::Nn, Method::Latent];

impl Method {
    fn name(self) -> &'static str {
        match self {
            Method::Paper => "paper",
            Method::Nn => "nn",
            Method::Latent => "latent",
        }
    }

    fn describe(self) -> &'static str {
        match self {
            Method::Paper => "paper: from the joints, x* inferred",
            Method::Nn => "nn: from the joints, nearest training row",
            Method::Latent => "latent: from the mean latent trajectory",
        }
    }
}

/// One demonstration given on the command line.
struct Demo {
    joints_path: PathBuf,
    data: Demonstration,
}

impl Demo {
    fn name(&self) -> String {
        file_name(&self.joints_path)
    }
}

/// What predicts the tilt: the model's predictors, built once for every demonstration.
struct Predictors {
    cross: CrossView,
    tilt: Posterior,
    trajectory: Matrix,
}

impl Predictors {
    /// (mean, variance) of the tilt for every row of `joints`. `paper` and `nn` are computed
    /// exactly as `dressflow infer --method` computes them; `latent` predicts row i of n at the
    /// trajectory's normalised time i / (n - 1), ignoring the joints.
    fn tilt(&self, method: Method, joints: &Matrix) -> Result<Vec<(f64, f64)>> {
        let rows = 0..joints.rows();
        let infer = match method {
            Method::Paper => PredictionMethod::Paper,
            Method::Nn => PredictionMethod::Nn,
            Method::Latent => {
                let times = unit_times(joints.rows());
                let pred = self.tilt.predict_along(&self.trajectory, &times, true)?;
                return Ok(rows
                    .map(|i| (average(pred.mean.row(i)), pred.variance.get(i, 0)))
                    .collect());
            }
        };
        rows.map(|i| predict_tilt(&self.cross, infer, joints.row(i)))
            .collect()
    }
}

/// `n` evenly spaced normalised times 0..1 (how training and the sampler place rows in time).
fn unit_times(n: usize) -> Vec<f64> {
    (0..n).map(|i| i as f64 / (n - 1).max(1) as f64).collect()
}

fn mae(predicted: &[(f64, f64)], recorded: &[f64]) -> f64 {
    let sum: f64 = predicted
        .iter()
        .zip(recorded)
        .map(|(p, r)| (p.0 - r).abs())
        .sum();
    sum / recorded.len() as f64
}

/// ARD weights divided by their maximum (what `model show` prints).
fn normalise(ard: &[f64]) -> Vec<f64> {
    let max = ard.iter().cloned().fold(f64::MIN, f64::max);
    ard.iter().map(|v| v / max).collect()
}

pub fn report(args: ReportArgs) -> Result<()> {
    ensure!(
        args.joints.len() == args.whill.len(),
        "give one --whill per --joints (got {} --joints and {} --whill): each demonstration is a joint-angle CSV and the WHILL movement CSV recorded with it",
        args.joints.len(),
        args.whill.len()
    );
    let model_path = &args.model;
    // The file error names the path and the cause; only what to do is added.
    let (header, params) = mrd::file::read(model_path)
        .map_err(|e| anyhow!("{e}; give a model file `dressflow train` wrote"))?;
    let mut model = Mrd::new(params)
        .with_context(|| format!("{} holds an invalid model", model_path.display()))?;
    ensure!(
        model.num_views() == 2,
        "{} has {} views; a report needs the joints and the tilt (2 views)",
        model_path.display(),
        model.num_views()
    );
    let ard = (0..2)
        .map(|v| model.input_sensitivity(v))
        .collect::<Result<Vec<_>, _>>()?;
    let weights: Vec<Vec<f64>> = ard.iter().map(|a| normalise(a)).collect();
    let (shared, private_joints, private_tilt) = factorize_space(&ard[0], &ard[1], args.threshold);
    let demos = args
        .joints
        .iter()
        .zip(&args.whill)
        .map(|(j, w)| load_fitting(&header, &model, model_path, j, w))
        .collect::<Result<Vec<_>>>()?;
    let dir = output_dir(&args.output)?;

    let predictors = Predictors {
        cross: CrossView::new(&mut model, 0, 1, args.threshold)?,
        tilt: model.posterior(1)?,
        trajectory: sampler_trajectory(model_path)?,
    };
    let mut predictions = Vec::new();
    for demo in &demos {
        let per_method = METHODS
            .iter()
            .map(|&m| predictors.tilt(m, &demo.data.joints))
            .collect::<Result<Vec<_>>>()
            .with_context(|| format!("predicting the tilt of {}", demo.joints_path.display()))?;
        predictions.push(per_method);
    }
    let maes: Vec<Vec<f64>> = demos
        .iter()
        .zip(&predictions)
        .map(|(d, per_method)| per_method.iter().map(|p| mae(p, &d.data.whill)).collect())
        .collect();

    let (latent_fig, plotted_dims) = fig6(&model, &weights, &shared, &predictors)?;
    let mut figures = Vec::new();
    if let Some(first) = demos.first() {
        figures.push(fig4(first, &header));
    }
    figures.push(fig5(
        &weights,
        &shared,
        [&private_joints, &private_tilt],
        args.threshold,
    ));
    figures.push(latent_fig);
    if !demos.is_empty() {
        figures.push(fig7a(&demos, &predictions));
        figures.push(fig7b(&demos, &maes));
    }
    let written = write_figures(&dir, figures)?;

    let demo_json: Vec<Value> = demos
        .iter()
        .zip(&args.whill)
        .zip(&maes)
        .map(|((d, whill), m)| {
            let per_method: serde_json::Map<String, Value> = METHODS
                .iter()
                .zip(m)
                .map(|(method, v)| (method.name().to_string(), json!(v)))
                .collect();
            json!({
                "joints": d.joints_path,
                "whill": whill,
                "rows": d.data.whill.len(),
                "mae": per_method,
            })
        })
        .collect();
    let numbers = json!({
        "model": model_path,
        "bound": header.bound,
        "threshold": args.threshold,
        "ard": weights,
        "shared_dims": shared,
        "private_dims": [private_joints, private_tilt],
        "latent_plot_dims": plotted_dims,
        "trajectory_steps": predictors.trajectory.rows(),
        "demonstrations": demo_json,
        "figures": figure_json(&written),
    });
    write_json(&dir.join("report.json"), &numbers)?;
    let tables = report_tables(
        &header,
        args.threshold,
        &weights,
        &shared,
        [&private_joints, &private_tilt],
        &demos,
        &maes,
    );
    write_index(
        &dir,
        &format!("MRD model {}", model_path.display()),
        &written,
        &tables,
    )?;
    println!(
        "wrote {} figures, index.html and report.json to {}",
        written.len(),
        dir.display()
    );
    Ok(())
}

/// A demonstration checked against the model it is to be predicted with.
fn load_fitting(
    header: &Header,
    model: &Mrd,
    model_path: &Path,
    joints: &Path,
    whill: &Path,
) -> Result<Demo> {
    let mut data = load_demonstration(joints, whill, 1)?;
    let trained = model.params().views[0].y.cols();
    ensure!(
        data.joints.cols() == trained,
        "{} has {} joint columns but {} was trained on {trained}; give the demonstrations of the model's robot",
        joints.display(),
        data.joints.cols(),
        model_path.display()
    );
    // Columns are matched by name: a model trained from recordings orders the joints as
    // dressflow does, the HSI2020 CSVs alphabetically per arm.
    if !header.joint_names.is_empty() && header.joint_names != data.joint_names {
        let columns = header
            .joint_names
            .iter()
            .map(|name| data.joint_names.iter().position(|n| n == name))
            .collect::<Option<Vec<usize>>>()
            .ok_or_else(|| {
                anyhow!(
                    "{}'s joint columns ({}) are not the ones {} was trained on ({}); give a demonstration of the model's joints",
                    joints.display(),
                    data.joint_names.join(","),
                    model_path.display(),
                    header.joint_names.join(",")
                )
            })?;
        let rows: Vec<Vec<f64>> = (0..data.joints.rows())
            .map(|i| columns.iter().map(|&c| data.joints.get(i, c)).collect())
            .collect();
        data.joints = Matrix::from_rows(&rows)?;
        data.joint_names = header.joint_names.clone();
    }
    Ok(Demo {
        joints_path: joints.to_owned(),
        data,
    })
}

/// The latent sampler's mean trajectory (T x Q), exactly as the operator plays it with its
/// default params: the operator itself, ticked offline until it has played every step.
fn sampler_trajectory(model_path: &Path) -> Result<Matrix> {
    let params = latent_sampler::LatentSamplerParams {
        model: model_path.to_owned(),
        home_s: 0.0,
        ..Default::default()
    };
    let fail = |e: operator::StepError| {
        anyhow!(
            "the latent sampler cannot play {}: {e}",
            model_path.display()
        )
    };
    let mut sampler = latent_sampler::Sampler::new(model_path, &params).map_err(fail)?;
    let steps = sampler.poses().len();
    let period = sampler.tick_period_ns().unwrap_or(1);
    let mut ctx = operator::Context::new(latent_sampler::KIND.outputs);
    let mut rows = Vec::with_capacity(steps);
    // One tick to start homing (0 s), one per step, one to finish.
    for tick in 0..steps as u64 + 2 {
        ctx.set_now_ns(tick * period);
        sampler
            .step(&mut ctx, operator::Event::Tick)
            .map_err(fail)?;
        for (_, body) in ctx.take_emitted() {
            if let Body::LatentPoint(p) = body {
                if p.phase == TrajectoryPhase::Playing {
                    rows.push(p.mean);
                }
            }
        }
    }
    ensure!(
        rows.len() == steps,
        "the latent sampler played {} of its {steps} steps",
        rows.len()
    );
    Ok(Matrix::from_rows(&rows)?)
}

fn axes(title: impl Into<String>, x: &str, y: &str) -> Axes {
    Axes {
        title: title.into(),
        x_label: x.into(),
        y_label: y.into(),
    }
}

fn dashed(mut s: Series) -> Series {
    s.dashed = true;
    s
}

/// A named figure and what its caption in index.html says.
struct Named {
    name: &'static str,
    caption: String,
    figure: Figure,
}

/// Fig. 4: the most-moving joint and the tilt of the first demonstration, as given (raw) and
/// after the training's preprocessing (causal median filter, cubic resampling).
fn fig4(demo: &Demo, header: &Header) -> Named {
    let pre = &header.config.preprocess;
    let d = &demo.data;
    let n = d.whill.len();
    let column = |j: usize| -> Vec<f64> { (0..n).map(|i| d.joints.get(i, j)).collect() };
    let span = |v: &[f64]| {
        v.iter().cloned().fold(f64::MIN, f64::max) - v.iter().cloned().fold(f64::MAX, f64::min)
    };
    let joint = (0..d.joints.cols())
        .max_by(|&a, &b| span(&column(a)).total_cmp(&span(&column(b))))
        .unwrap_or(0);
    let joint_name = d.joint_names.get(joint).cloned().unwrap_or_default();
    let raw_t = unit_times(n);
    let at = unit_times(pre.samples);
    let panel = |title: String, y_label: &str, raw: Vec<f64>| {
        let rows: Vec<Vec<f64>> = raw.iter().map(|&v| vec![v]).collect();
        let filtered: Vec<f64> = signal::median_filter(&rows, pre.median_window)
            .into_iter()
            .map(|r| r[0])
            .collect();
        let processed = signal::cubic_resample(&raw_t, &filtered, &at);
        Panel::Lines(LineChart {
            axes: axes(title, "time (normalised)", y_label),
            series: vec![
                dashed(Series::line("raw", PALETTE[1], zip(&raw_t, &raw))),
                Series::line(
                    format!(
                        "median filter ({}) + cubic resampling ({})",
                        pre.median_window, pre.samples
                    ),
                    PALETTE[0],
                    zip(&at, &processed),
                ),
            ],
            limits: vec![],
        })
    };
    Named {
        name: "fig4",
        caption: format!(
            "Fig. 4: preprocessing of {}: joint `{joint_name}` (the one that moves most) and the joystick's forward tilt, as given and as training preprocesses them.",
            demo.name()
        ),
        figure: Figure {
            title: format!("Fig. 4  Preprocessing of {}", demo.name()),
            columns: 1,
            panel_size: WIDE,
            panels: vec![
                panel(format!("joint {joint_name}"), "angle (rad)", column(joint)),
                panel(
                    "WHILL joystick forward tilt".into(),
                    "tilt (joystick units)",
                    d.whill.clone(),
                ),
            ],
        },
    }
}

fn zip(x: &[f64], y: &[f64]) -> Vec<(f64, f64)> {
    x.iter().copied().zip(y.iter().copied()).collect()
}

/// Fig. 5: each view's ARD weights per latent dim, shared and private dims marked.
fn fig5(
    weights: &[Vec<f64>],
    shared: &[usize],
    private: [&Vec<usize>; 2],
    threshold: f64,
) -> Named {
    let q = weights[0].len();
    let panel = |view: usize, name: &str| {
        let pick = |keep: &dyn Fn(usize) -> bool| -> Vec<Option<f64>> {
            (0..q)
                .map(|d| keep(d).then_some(weights[view][d]))
                .collect()
        };
        let is_shared = |d: usize| shared.contains(&d);
        let is_private = |d: usize| private[view].contains(&d);
        Panel::Bars(BarChart {
            axes: axes(format!("{name} view"), "latent dim", "ARD weight / max"),
            categories: (0..q).map(|d| d.to_string()).collect(),
            series: vec![
                BarSeries {
                    label: "shared".into(),
                    color: PALETTE[0],
                    values: pick(&is_shared),
                },
                BarSeries {
                    label: format!("private to the {name}"),
                    color: PALETTE[1],
                    values: pick(&is_private),
                },
                BarSeries {
                    label: "not relevant".into(),
                    color: Rgb::GREY,
                    values: pick(&|d| !is_shared(d) && !is_private(d)),
                },
            ],
            limits: vec![Limit {
                label: "threshold".into(),
                value: threshold,
                color: Rgb::RED,
            }],
            value_decimals: Some(2),
        })
    };
    Named {
        name: "fig5",
        caption: format!(
            "Fig. 5: ARD weights (sf²/l², divided by the view's largest) per latent dim; a dim is relevant to a view above the threshold {threshold}, shared when relevant to both. Shared dims: {shared:?}."
        ),
        figure: Figure {
            title: "Fig. 5  ARD weights of each latent dimension".into(),
            columns: 2,
            panel_size: BARS,
            panels: vec![panel(0, "joints"), panel(1, "tilt")],
        },
    }
}

/// Fig. 6: the training latent means in the two most relevant shared dims (by the sum of the
/// views' normalised weights), the sampler's mean trajectory, and the tilt's predictive
/// variance behind them (the other dims at their training mean, as the sampler holds the dims
/// it does not play). Returns the dims drawn.
fn fig6(
    model: &Mrd,
    weights: &[Vec<f64>],
    shared: &[usize],
    predictors: &Predictors,
) -> Result<(Named, [usize; 2])> {
    let mu = &model.params().mu;
    let q = mu.cols();
    ensure!(
        q >= 2,
        "the model has {q} latent dim: there is no 2-D latent space to draw"
    );
    let score = |d: usize| weights[0][d] + weights[1][d];
    let mut candidates: Vec<usize> = if shared.len() >= 2 {
        shared.to_vec()
    } else {
        (0..q).collect()
    };
    candidates.sort_by(|&a, &b| score(b).total_cmp(&score(a)));
    let (a, b) = (candidates[0], candidates[1]);
    let n = mu.rows();
    let time = unit_times(n);
    let points: Vec<(f64, f64, f64)> = (0..n)
        .map(|i| (mu.get(i, a), mu.get(i, b), time[i]))
        .collect();
    let path: Vec<(f64, f64)> = (0..predictors.trajectory.rows())
        .map(|i| {
            (
                predictors.trajectory.get(i, a),
                predictors.trajectory.get(i, b),
            )
        })
        .collect();
    let padded = |v: Vec<f64>| {
        let (lo, hi) = v
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(l, h), &x| {
                (l.min(x), h.max(x))
            });
        let pad = 0.1 * (hi - lo).max(1e-6);
        (lo - pad, hi + pad)
    };
    let x_range = padded(
        points
            .iter()
            .map(|p| p.0)
            .chain(path.iter().map(|p| p.0))
            .collect(),
    );
    let y_range = padded(
        points
            .iter()
            .map(|p| p.1)
            .chain(path.iter().map(|p| p.1))
            .collect(),
    );
    let mean: Vec<f64> = (0..q)
        .map(|d| (0..n).map(|i| mu.get(i, d)).sum::<f64>() / n as f64)
        .collect();
    let centre = |range: (f64, f64), k: usize| {
        range.0 + (k as f64 + 0.5) * (range.1 - range.0) / GRID as f64
    };
    let mut grid = Vec::with_capacity(GRID * GRID * q);
    for iy in 0..GRID {
        for ix in 0..GRID {
            let mut x = mean.clone();
            x[a] = centre(x_range, ix);
            x[b] = centre(y_range, iy);
            grid.extend(x);
        }
    }
    let variance = predictors
        .tilt
        .predict(&Matrix::new(GRID * GRID, q, grid)?, true)?
        .variance;
    let values: Vec<Vec<f64>> = (0..GRID)
        .map(|iy| {
            (0..GRID)
                .map(|ix| variance.get(iy * GRID + ix, 0))
                .collect()
        })
        .collect();
    let which = if shared.len() >= 2 {
        "the two most relevant shared dims".to_string()
    } else {
        format!("fewer than two shared dims ({shared:?}): the two most relevant dims overall")
    };
    let named = Named {
        name: "fig6",
        caption: format!(
            "Fig. 6: latent space in dims {a} and {b} ({which}): training latent means coloured by time, the latent sampler's mean trajectory, and the tilt view's predictive variance (with noise) as the background, the other dims at their training mean."
        ),
        figure: Figure {
            title: format!(
                "Fig. 6  Latent space in dims {a} and {b}{}",
                if shared.len() >= 2 { "" } else { " (not both shared)" }
            ),
            columns: 1,
            panel_size: LATENT,
            panels: vec![Panel::Latent(LatentMap {
                axes: axes(
                    which.clone(),
                    &format!("latent dim {a}"),
                    &format!("latent dim {b}"),
                ),
                heat: Heat {
                    label: "tilt predictive variance (joystick units²)".into(),
                    x_range,
                    y_range,
                    values,
                },
                points,
                points_label: "training latent means".into(),
                path,
                path_label: "latent sampler's mean trajectory".into(),
            })],
        },
    };
    Ok((named, [a, b]))
}

/// Fig. 7a: predicted against recorded tilt over time, one panel per demonstration.
fn fig7a(demos: &[Demo], predictions: &[Vec<Vec<(f64, f64)>>]) -> Named {
    let panels = demos
        .iter()
        .zip(predictions)
        .map(|(demo, per_method)| {
            let t = unit_times(demo.data.whill.len());
            let mut series = vec![Series::line(
                "recorded",
                Rgb::BLACK,
                zip(&t, &demo.data.whill),
            )];
            for ((method, predicted), color) in METHODS.iter().zip(per_method).zip(PALETTE) {
                let mut s = Series::line(
                    method.describe(),
                    color,
                    t.iter().zip(predicted).map(|(&x, p)| (x, p.0)).collect(),
                );
                s.band = t
                    .iter()
                    .zip(predicted)
                    .map(|(&x, &(m, v))| (x, m - 2.0 * v.sqrt(), m + 2.0 * v.sqrt()))
                    .collect();
                series.push(s);
            }
            Panel::Lines(LineChart {
                axes: axes(
                    demo.name(),
                    "time (normalised)",
                    "forward tilt (joystick units)",
                ),
                series,
                limits: vec![],
            })
        })
        .collect();
    Named {
        name: "fig7a",
        caption: "Fig. 7a: the WHILL tilt predicted by each method against the recorded one; the bands are ±2σ of the predictive variance (with noise).".into(),
        figure: Figure {
            title: "Fig. 7a  Predicted WHILL movement (±2σ)".into(),
            columns: 1,
            panel_size: WIDE,
            panels,
        },
    }
}

/// Fig. 7b: each method's mean absolute error against the recorded tilt, per demonstration.
fn fig7b(demos: &[Demo], maes: &[Vec<f64>]) -> Named {
    let series = METHODS
        .iter()
        .enumerate()
        .zip(PALETTE)
        .map(|((k, method), color)| BarSeries {
            label: method.name().into(),
            color,
            values: maes.iter().map(|m| Some(m[k])).collect(),
        })
        .collect();
    Named {
        name: "fig7b",
        caption: "Fig. 7b: mean absolute error of each method's predicted tilt against the recorded tilt.".into(),
        figure: Figure {
            title: "Fig. 7b  MAE of the WHILL movement predictions".into(),
            columns: 1,
            panel_size: BARS,
            panels: vec![Panel::Bars(BarChart {
                axes: axes("", "demonstration", "MAE (joystick units)"),
                categories: demos.iter().map(Demo::name).collect(),
                series,
                limits: vec![],
                value_decimals: Some(3),
            })],
        },
    }
}

/// A weight for the table: small ones in scientific notation, so they do not read as 0.
fn weight(v: f64) -> String {
    if v != 0.0 && v.abs() < 1e-3 {
        format!("{v:.2e}")
    } else {
        format!("{v:.4}")
    }
}

fn report_tables(
    header: &Header,
    threshold: f64,
    weights: &[Vec<f64>],
    shared: &[usize],
    private: [&Vec<usize>; 2],
    demos: &[Demo],
    maes: &[Vec<f64>],
) -> String {
    let q = weights[0].len();
    let mut html = format!(
        "<h2>Model</h2>\n<p>bound {:.3}; {} rows; {}; shared dims {:?}, private to the joints {:?}, private to the tilt {:?}</p>\n",
        header.bound,
        header.rows,
        escape(&header.written_by),
        shared,
        private[0],
        private[1]
    );
    let head: Vec<String> = std::iter::once("view".to_string())
        .chain((0..q).map(|d| format!("dim {d}")))
        .collect();
    let rows: Vec<Vec<String>> = ["joints", "tilt"]
        .iter()
        .zip(weights)
        .map(|(name, w)| {
            std::iter::once(name.to_string())
                .chain(w.iter().map(|&v| weight(v)))
                .collect()
        })
        .collect();
    html += &format!(
        "<h3>ARD weights (divided by the view's largest; relevant above {threshold})</h3>\n"
    );
    html += &table(&head, &rows);
    if !demos.is_empty() {
        let head: Vec<String> = std::iter::once("demonstration".to_string())
            .chain(METHODS.iter().map(|m| format!("MAE {}", m.name())))
            .collect();
        let rows: Vec<Vec<String>> = demos
            .iter()
            .zip(maes)
            .map(|(d, m)| {
                std::iter::once(d.name())
                    .chain(m.iter().map(|v| format!("{v:.4}")))
                    .collect()
            })
            .collect();
        html += "<h3>Tilt prediction error (joystick units)</h3>\n";
        html += &table(&head, &rows);
    }
    html
}

// ---------------------------------------------------------------------------------------
// dressflow plot

/// Every reason the gate gives, one timeline row each, in the order `msg` declares them.
const REASONS: [SafetyReason; 12] = [
    SafetyReason::StaleJointState,
    SafetyReason::StalePrediction,
    SafetyReason::HighVariance,
    SafetyReason::NonFiniteInput,
    SafetyReason::Clearance,
    SafetyReason::UpstreamLost,
    SafetyReason::EStop,
    SafetyReason::ForwardClamped,
    SafetyReason::SlewLimited,
    SafetyReason::ArmClamped,
    SafetyReason::NoInput,
    SafetyReason::NotPlaying,
];

/// A recording's samples on the keys of its graph's nodes.
struct Session<'a> {
    path: &'a Path,
    graph: Graph,
    messages: Vec<RecordedMessage>,
    start_ns: u64,
}

impl Session<'_> {
    /// The node of `kind`, found by kind (node ids are the graph author's choice).
    fn node(&self, kind: &OperatorKind) -> Option<&NodeSpec> {
        self.graph.nodes.iter().find(|n| n.operator == kind.name)
    }

    /// (seconds since the recording's start, body) of every sample on `key`, in stamp order.
    fn series(&self, key: &str) -> Result<Vec<(f64, Body)>> {
        self.messages
            .iter()
            .filter(|m| m.channel.key == key)
            .map(|m| {
                let t = m.log_time_ns.saturating_sub(self.start_ns) as f64 * 1e-9;
                Ok((t, m.sample()?.body))
            })
            .collect()
    }

    /// The samples of `kind`'s `output`, refusing a recording that has none.
    fn required(&self, kind: &OperatorKind, output: Port, what: &str) -> Result<Vec<(f64, Body)>> {
        let key = self.node(kind).map(|n| self.graph.key(&n.id, output.name));
        let samples = match &key {
            Some(k) => self.series(k)?,
            None => Vec::new(),
        };
        if samples.is_empty() {
            let mut channels: Vec<&str> = self
                .messages
                .iter()
                .map(|m| m.channel.key.as_str())
                .collect();
            channels.sort_unstable();
            channels.dedup();
            bail!(
                "{}: no {what} (the {} node's `{}`{}) in the recording (channels: {}); plot a session recording, made by `dressflow launch` with the recorder running",
                self.path.display(),
                kind.name,
                output.name,
                key.map_or_else(|| ", and the graph has no such node".to_string(), |k| format!(", key {k}")),
                if channels.is_empty() { "none".to_string() } else { channels.join(", ") }
            );
        }
        Ok(samples)
    }
}

pub fn plot(args: PlotArgs) -> Result<()> {
    let path = &args.recording;
    let reader = RecordingReader::open(path).map_err(|e| {
        anyhow!("{e}; give a recording `dressflow launch` wrote (the recorder's `dir`)")
    })?;
    let meta = reader.graph()?;
    let graph: Graph = serde_yaml::from_str(&meta.yaml)
        .with_context(|| format!("the graph stored in {} does not parse", path.display()))?;
    let session = Session {
        path,
        graph,
        messages: reader.messages_by_time()?,
        start_ns: reader.info().start_ns.unwrap_or(0),
    };
    let distance: Vec<(f64, f64)> = session
        .required(&whill_bridge::KIND, whill_bridge::STATE, "WHILL state")?
        .into_iter()
        .filter_map(|(t, b)| match b {
            Body::WheelchairState(s) => s.distance_to_robot_m.map(|d| (t, d)),
            _ => None,
        })
        .collect();
    ensure!(
        !distance.is_empty(),
        "{}: the WHILL bridge never knew its distance to the robot base (`distance_to_robot_m` is always empty); give the bridge a `start_distance_m` or a range sensor",
        path.display()
    );
    let commands: Vec<(f64, f64)> = session
        .required(
            &safety_gate::KIND,
            safety_gate::WHEELCHAIR_COMMAND,
            "wheelchair commands",
        )?
        .into_iter()
        .filter_map(|(t, b)| match b {
            Body::WheelchairCommand(c) => Some((t, f64::from(c.forward))),
            _ => None,
        })
        .collect();
    let statuses: Vec<(f64, Vec<SafetyReason>)> = session
        .required(
            &safety_gate::KIND,
            safety_gate::STATUS,
            "safety gate status",
        )?
        .into_iter()
        .filter_map(|(t, b)| match b {
            Body::SafetyStatus(s) => Some((t, s.reasons)),
            _ => None,
        })
        .collect();
    let gate = session
        .node(&safety_gate::KIND)
        .ok_or_else(|| anyhow!("{}: the graph has no safety gate", path.display()))?;
    let gate_params: safety_gate::SafetyGateParams =
        operator::parse_params(&gate.params).map_err(|e| {
            anyhow!(
                "{}: the safety gate's param `{}`: {}",
                path.display(),
                e.path,
                e.message
            )
        })?;
    let clearance = gate_params.clearance_m;
    let predictions = gate_predictions(&session, gate)?;
    let tracking = tracking_errors(&session)?;

    let mut notes = Vec::new();
    let end = session.messages.last().map_or(0.0, |m| {
        m.log_time_ns.saturating_sub(session.start_ns) as f64 * 1e-9
    });
    let spans = reason_spans(&statuses, end);
    let mut figures = vec![
        distance_figure(&distance, clearance),
        command_figure(&commands, predictions.as_ref()),
        reasons_figure(&spans, end),
    ];
    match &tracking {
        Some(t) => figures.push(tracking_figure(t)),
        None => notes.push(
            "No arm tracking figure: the recording holds no latent-sampler joint commands or no Baxter joint states while commands were given.".to_string(),
        ),
    }
    if predictions.is_none() {
        notes.push(
            "The recording holds no predicted tilt on the safety gate's `prediction` input."
                .to_string(),
        );
    }
    let dir = output_dir(&args.output)?;
    let written = write_figures(&dir, figures)?;

    let (closest_at, closest) = distance
        .iter()
        .copied()
        .min_by(|a, b| a.1.total_cmp(&b.1))
        .unwrap_or_default();
    let max_command = commands
        .iter()
        .map(|c| c.1)
        .fold(f64::NEG_INFINITY, f64::max);
    let held: BTreeMap<String, f64> = REASONS
        .iter()
        .zip(&spans)
        .filter(|(_, s)| !s.is_empty())
        .map(|(r, s)| (reason_name(*r), s.iter().map(|(a, b)| b - a).sum()))
        .collect();
    let tracking_json = tracking.as_ref().map(|t| {
        let max: BTreeMap<&str, f64> = JOINT_NAMES
            .iter()
            .zip(&t.errors)
            .map(|(n, e)| (*n, e.iter().map(|p| p.1.abs()).fold(0.0, f64::max)))
            .collect();
        json!({ "samples": t.errors[0].len(), "max_abs_error_rad": max })
    });
    let numbers = json!({
        "recording": path,
        "graph": meta.name,
        "duration_s": end,
        "clearance_m": clearance,
        "min_distance_m": closest,
        "min_distance_at_s": closest_at,
        "distance_samples": distance.len(),
        "max_command": max_command,
        "command_samples": commands.len(),
        "max_predicted_tilt": predictions.as_ref().map(|p| p.iter().map(|x| x.1).fold(f64::NEG_INFINITY, f64::max)),
        "reasons_held_s": held,
        "tracking": tracking_json,
        "notes": notes,
        "figures": figure_json(&written),
    });
    write_json(&dir.join("plot.json"), &numbers)?;
    let mut html = format!(
        "<h2>Session</h2>\n<p>graph <code>{}</code>, {:.1} s recorded; closest approach {:.3} m at {:.1} s (clearance {:.3} m); largest forward command {}</p>\n",
        escape(&meta.name),
        end,
        closest,
        closest_at,
        clearance,
        max_command
    );
    let rows: Vec<Vec<String>> = held
        .iter()
        .map(|(r, s)| vec![r.clone(), format!("{s:.2}")])
        .collect();
    html += "<h3>Gate interventions</h3>\n";
    html += &table(&["reason".into(), "held (s)".into()], &rows);
    for n in &notes {
        html += &format!("<p>{}</p>\n", escape(n));
    }
    write_index(
        &dir,
        &format!("Session {}", path.display()),
        &written,
        &html,
    )?;
    println!(
        "wrote {} figures, index.html and plot.json to {}",
        written.len(),
        dir.display()
    );
    Ok(())
}

/// (s, tilt mean, tilt variance) of what feeds the gate's `prediction` input (the MRD
/// inferencer in a session, the teleop operator in a demonstration); None if nothing did.
fn gate_predictions(session: &Session, gate: &NodeSpec) -> Result<Option<Vec<(f64, f64, f64)>>> {
    let Some((node, output)) = gate
        .inputs
        .get(safety_gate::PREDICTION.name)
        .and_then(|source| source.split_once('/'))
    else {
        return Ok(None);
    };
    let points: Vec<(f64, f64, f64)> = session
        .series(&session.graph.key(node, output))?
        .into_iter()
        .filter_map(|(t, b)| match b {
            Body::WheelchairPrediction(p) => Some((t, p.tilt_mean, p.tilt_variance)),
            _ => None,
        })
        .collect();
    Ok((!points.is_empty()).then_some(points))
}

/// Per joint (dressflow order), (s, joint state − command) at every joint state while the
/// sampler commanded, the command interpolated linearly to the state's time.
struct Tracking {
    errors: Vec<Vec<(f64, f64)>>,
}

fn tracking_errors(session: &Session) -> Result<Option<Tracking>> {
    let key_of = |kind: &OperatorKind, port: Port| {
        session
            .node(kind)
            .map(|n| session.graph.key(&n.id, port.name))
    };
    let (Some(command_key), Some(state_key)) = (
        key_of(&latent_sampler::KIND, latent_sampler::JOINT_COMMAND),
        key_of(&baxter_bridge::KIND, baxter_bridge::JOINT_STATE),
    ) else {
        return Ok(None);
    };
    // Commands as (s, positions in dressflow order); a later command at the same stamp wins,
    // so the times stay strictly increasing for the interpolation.
    let mut commands: Vec<(f64, [f64; 14])> = Vec::new();
    for (t, body) in session.series(&command_key)? {
        let Body::JointCommand(c) = body else {
            continue;
        };
        let mut q = [f64::NAN; 14];
        for arm in [&c.left, &c.right] {
            for (name, &v) in arm.names.iter().zip(&arm.positions) {
                if let Some(j) = JOINT_NAMES.iter().position(|n| n == name) {
                    q[j] = v;
                }
            }
        }
        match commands.last_mut() {
            Some(last) if last.0 >= t => last.1 = q,
            _ => commands.push((t, q)),
        }
    }
    let (Some(first), Some(last)) = (commands.first(), commands.last()) else {
        return Ok(None);
    };
    let (t0, t1) = (first.0, last.0);
    let times: Vec<f64> = commands.iter().map(|c| c.0).collect();
    let columns: Vec<Vec<f64>> = (0..14)
        .map(|j| commands.iter().map(|c| c.1[j]).collect())
        .collect();
    let mut errors = vec![Vec::new(); 14];
    for (t, body) in session.series(&state_key)? {
        let Body::JointState(s) = body else { continue };
        if t < t0 || t > t1 {
            continue;
        }
        for (j, e) in errors.iter_mut().enumerate() {
            let commanded = signal::linear(&times, &columns[j], t);
            if commanded.is_finite() {
                e.push((t, s.positions[j] - commanded));
            }
        }
    }
    Ok(errors
        .iter()
        .all(|e| !e.is_empty())
        .then_some(Tracking { errors }))
}

fn reason_name(r: SafetyReason) -> String {
    serde_json::to_value(r)
        .ok()
        .and_then(|v| v.as_str().map(str::to_owned))
        .unwrap_or_else(|| format!("{r:?}"))
}

/// Per reason (in [`REASONS`] order), the spans where the gate gave it: a status holds from
/// its stamp to the next one's (the last to `end`).
fn reason_spans(statuses: &[(f64, Vec<SafetyReason>)], end: f64) -> Vec<Vec<(f64, f64)>> {
    let mut rows = vec![Vec::<(f64, f64)>::new(); REASONS.len()];
    for (i, (t, reasons)) in statuses.iter().enumerate() {
        let until = statuses.get(i + 1).map_or(end.max(*t), |next| next.0);
        for r in reasons {
            let Some(row) = REASONS.iter().position(|x| x == r).map(|k| &mut rows[k]) else {
                continue;
            };
            match row.last_mut() {
                Some(span) if span.1 == *t => span.1 = until,
                _ => row.push((*t, until)),
            }
        }
    }
    rows
}

/// Every `k`-th point, so that at most [`MAX_POINTS`] are drawn.
fn thin<T: Copy>(points: &[T]) -> Vec<T> {
    let step = points.len().div_ceil(MAX_POINTS).max(1);
    points.iter().step_by(step).copied().collect()
}

fn line_figure(name: &'static str, caption: String, title: &str, panels: Vec<Panel>) -> Named {
    Named {
        name,
        caption,
        figure: Figure {
            title: title.into(),
            columns: 1,
            panel_size: WIDE,
            panels,
        },
    }
}

fn distance_figure(distance: &[(f64, f64)], clearance: f64) -> Named {
    line_figure(
        "distance",
        "The WHILL bridge's distance from the chair's front to the robot base (for a dead-reckoned chair, the smallest consistent with what it was sent), and the safety gate's clearance.".into(),
        "Distance to the robot base",
        vec![Panel::Lines(LineChart {
            axes: axes("", "time (s)", "distance (m)"),
            series: vec![Series::line("distance to the robot base", PALETTE[0], thin(distance))],
            limits: vec![Limit {
                label: "clearance".into(),
                value: clearance,
                color: Rgb::RED,
            }],
        })],
    )
}

fn command_figure(commands: &[(f64, f64)], predictions: Option<&Vec<(f64, f64, f64)>>) -> Named {
    let mut series = vec![Series::line(
        "gate's forward command",
        PALETTE[0],
        thin(commands),
    )];
    if let Some(p) = predictions {
        let p = thin(p);
        let mut s = Series::line(
            "predicted tilt (±2σ)",
            PALETTE[1],
            p.iter().map(|x| (x.0, x.1)).collect(),
        );
        s.band = p
            .iter()
            .map(|&(t, m, v)| (t, m - 2.0 * v.sqrt(), m + 2.0 * v.sqrt()))
            .collect();
        series.push(s);
    }
    line_figure(
        "command",
        "The safety gate's wheelchair command (forward tilt) and the tilt predicted on its `prediction` input, with ±2σ of the predictive variance.".into(),
        "Wheelchair command and predicted tilt",
        vec![Panel::Lines(LineChart {
            axes: axes("", "time (s)", "forward tilt (joystick units)"),
            series,
            limits: vec![],
        })],
    )
}

fn reasons_figure(spans: &[Vec<(f64, f64)>], end: f64) -> Named {
    let rows = REASONS
        .iter()
        .zip(spans)
        .map(|(r, s)| TimelineRow {
            label: reason_name(*r),
            spans: s.clone(),
        })
        .collect();
    line_figure(
        "reasons",
        "Why the safety gate held or limited the chair: one row per reason, shaded where the gate gave it.".into(),
        "Safety gate interventions",
        vec![Panel::Timeline(Timeline {
            axes: axes("", "time (s)", ""),
            x_range: (0.0, end.max(1e-3)),
            rows,
        })],
    )
}

fn tracking_figure(t: &Tracking) -> Named {
    let arm = |title: &str, joints: std::ops::Range<usize>| {
        Panel::Lines(LineChart {
            axes: axes(title, "time (s)", "joint state − command (rad)"),
            series: joints
                .map(|j| {
                    Series::line(
                        JOINT_NAMES[j],
                        PALETTE[j % PALETTE.len()],
                        thin(&t.errors[j]),
                    )
                })
                .collect(),
            limits: vec![],
        })
    };
    line_figure(
        "tracking",
        "Arm tracking error per joint: the Baxter bridge's joint state minus the latent sampler's joint command, interpolated to the state's time.".into(),
        "Arm tracking error",
        vec![arm("left arm", 0..7), arm("right arm", 7..14)],
    )
}

// ---------------------------------------------------------------------------------------
// Files

/// Creates the output directory, naming it if that fails.
fn output_dir(dir: &Path) -> Result<PathBuf> {
    std::fs::create_dir_all(dir).with_context(|| {
        format!(
            "cannot create the output directory {}; give a writable one with -o",
            dir.display()
        )
    })?;
    Ok(dir.to_owned())
}

/// A written figure and its caption.
struct Drawn {
    name: &'static str,
    caption: String,
    files: Written,
}

fn write_figures(dir: &Path, figures: Vec<Named>) -> Result<Vec<Drawn>> {
    figures
        .into_iter()
        .map(|n| {
            let files = n.figure.write(dir, n.name)?;
            Ok(Drawn {
                name: n.name,
                caption: n.caption,
                files,
            })
        })
        .collect()
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

fn figure_json(drawn: &[Drawn]) -> Vec<Value> {
    drawn
        .iter()
        .map(|d| {
            json!({
                "name": d.name,
                "svg": file_name(&d.files.svg),
                "png": file_name(&d.files.png),
                "width": d.files.size.0,
                "height": d.files.size.1,
            })
        })
        .collect()
}

fn write_json(path: &Path, value: &Value) -> Result<()> {
    let text = serde_json::to_string_pretty(value)?;
    std::fs::write(path, text + "\n").with_context(|| format!("cannot write {}", path.display()))
}

fn escape(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
}

fn table(head: &[String], rows: &[Vec<String>]) -> String {
    let cells = |tag: &str, row: &[String]| -> String {
        row.iter()
            .map(|c| format!("<{tag}>{}</{tag}>", escape(c)))
            .collect()
    };
    let mut html = format!("<table>\n<tr>{}</tr>\n", cells("th", head));
    for r in rows {
        html += &format!("<tr>{}</tr>\n", cells("td", r));
    }
    html + "</table>\n"
}

/// index.html: every figure (its SVG, linking the PNG) with its caption, then the numbers.
fn write_index(dir: &Path, title: &str, drawn: &[Drawn], numbers_html: &str) -> Result<()> {
    let mut html = format!(
        "<!DOCTYPE html>\n<html lang=\"en\">\n<head>\n<meta charset=\"utf-8\">\n<title>{t}</title>\n<style>\nbody {{ font-family: sans-serif; max-width: 1150px; margin: 2em auto; color: #222; }}\nimg {{ max-width: 100%; border: 1px solid #ddd; }}\nfigure {{ margin: 2em 0; }}\ntable {{ border-collapse: collapse; margin: 1em 0; }}\nth, td {{ border: 1px solid #bbb; padding: 0.25em 0.6em; text-align: right; }}\nth:first-child, td:first-child {{ text-align: left; }}\n</style>\n</head>\n<body>\n<h1>{t}</h1>\n",
        t = escape(title)
    );
    html += numbers_html;
    for d in drawn {
        let (svg, png) = (file_name(&d.files.svg), file_name(&d.files.png));
        html += &format!(
            "<figure id=\"{name}\">\n<img src=\"{svg}\" alt=\"{alt}\">\n<figcaption>{caption} (<a href=\"{png}\">PNG</a>)</figcaption>\n</figure>\n",
            name = d.name,
            svg = escape(&svg),
            alt = escape(&d.caption),
            caption = escape(&d.caption),
            png = escape(&png),
        );
    }
    html += "</body>\n</html>\n";
    let path = dir.join("index.html");
    std::fs::write(&path, html).with_context(|| format!("cannot write {}", path.display()))
}
