//! `train`, `infer`, `model show`, `bench mrd`: the MRD model tools.
//!
//! Data and recipes come from the `mrd` crate; this file only parses arguments, reports
//! progress and formats output. stdout carries the command's result (CSV, JSON, tables);
//! progress and logs go to stderr.
use dressing::progress::ProgressLine;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, ensure, Context, Result};
use clap::{Args, Subcommand};
use mrd::cross_view::{factorize_space, CrossView, ARD_THRESHOLD};
use mrd::data::{load_demonstration, load_joints};
use mrd::file::{self, Header};
use mrd::init::{initialise, Initialisation};
use mrd::matrix::Matrix;
use mrd::model::{FixedViews, Mrd};
use mrd::recipe::TrainConfig;
use mrd::train::{initial_model, train as run_recipe, Trained};
use msg::PredictionMethod;

#[derive(Args)]
pub struct TrainArgs {
    /// Recordings (.mcap) to train from, through the preprocessor's offline path.
    pub recordings: Vec<PathBuf>,
    /// Joint-angle CSV (timestamp + 14 joints, HSI2020 layout).
    #[arg(long, requires = "whill")]
    pub joints: Option<PathBuf>,
    /// WHILL movement CSV (timestamp,movement), rows paired with --joints by index.
    #[arg(long, requires = "joints")]
    pub whill: Option<PathBuf>,
    /// Model file to write.
    #[arg(short, long)]
    pub output: PathBuf,
    /// Seed of the initialisation and of the WHILL copies' noise.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Train from this many starts (seeds --seed, --seed + 1, ...) and keep the model with
    /// the highest bound: the recipe stops in a local optimum from some starts.
    #[arg(long, default_value_t = 1, conflicts_with = "init_from")]
    pub starts: u64,
    /// Training recipe (YAML); keys left out keep the published recipe's values.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Start from GPy's exported q(X) and Z (a golden JSON or its `init` object).
    #[arg(long)]
    pub init_from: Option<PathBuf>,
}

#[derive(Args)]
pub struct InferArgs {
    /// Model file written by `dressflow train`.
    pub model: PathBuf,
    /// Joint-angle CSV to predict the WHILL tilt for.
    #[arg(long)]
    pub joints: PathBuf,
    #[arg(long, value_enum, default_value = "paper")]
    pub method: PredictionMethod,
    /// Threshold on max-normalised ARD weights for the shared/private split (paper method).
    #[arg(long, default_value_t = ARD_THRESHOLD)]
    pub threshold: f64,
}

#[derive(Args)]
pub struct ModelArgs {
    #[command(subcommand)]
    command: ModelCommand,
}

#[derive(Subcommand)]
enum ModelCommand {
    /// Print the bound, the ARD weights and the shared/private split.
    Show(ShowArgs),
}

#[derive(Args)]
struct ShowArgs {
    file: PathBuf,
    /// One JSON object instead of text.
    #[arg(long)]
    json: bool,
    #[arg(long, default_value_t = ARD_THRESHOLD)]
    threshold: f64,
}

pub fn train(args: TrainArgs) -> Result<()> {
    let config = match &args.config {
        Some(path) => TrainConfig::from_yaml_file(path)?,
        None => TrainConfig::default(),
    };
    let demo = match (&args.joints, &args.whill) {
        (Some(joints), Some(whill)) if args.recordings.is_empty() => {
            load_demonstration(joints, whill, config.inducing)?
        }
        (None, None) if !args.recordings.is_empty() => {
            let pre = &config.preprocess;
            let demo = dressing::dataset::demonstrations(
                &args.recordings,
                &dressing::dataset::OfflinePreprocess {
                    median_window: pre.median_window,
                    samples: pre.samples,
                },
            )?;
            ensure!(
                demo.whill.len() >= config.inducing,
                "the recordings give {} rows, fewer than the {} inducing points of the recipe; raise `preprocess.samples` in the config",
                demo.whill.len(),
                config.inducing
            );
            demo
        }
        _ => {
            bail!("give either recordings (REC.mcap ...) or --joints J.csv --whill W.csv, not both")
        }
    };
    // Each start: the WHILL copies' noise and the initialisation from one seed. The recipe
    // reaches different optima from different starts; the highest bound is kept.
    let start = |seed: u64| -> Result<(Trained, String)> {
        let views = config.views(&demo, seed);
        let (init, how) = match &args.init_from {
            Some(path) => {
                let text = std::fs::read_to_string(path)
                    .with_context(|| format!("reading {}", path.display()))?;
                let init = Initialisation::from_gpy_json(&text)
                    .with_context(|| format!("in {}", path.display()))?;
                ensure!(
                    init.mu.rows() == demo.whill.len() && init.lengthscale.len() == config.latent_dims(),
                    "{} starts {} points in {} latent dims, but the data has {} rows and the recipe {} dims",
                    path.display(),
                    init.mu.rows(),
                    init.lengthscale.len(),
                    demo.whill.len(),
                    config.latent_dims()
                );
                (init, format!("gpy json {}", path.display()))
            }
            None => {
                let init = initialise(
                    &[&views[0], &views[1]],
                    &config.latent_blocks,
                    config.inducing,
                    seed,
                )?;
                (init, format!("pca seed {seed}"))
            }
        };
        let model = initial_model(&config, &views, &init)?;
        let mut progress = ProgressLine::new();
        let trained = run_recipe(&config, model, &mut |p| progress.update(p))?;
        progress.finish();
        Ok((trained, how))
    };
    ensure!(args.starts >= 1, "--starts must be at least 1");
    let started = Instant::now();
    let mut best: Option<(Trained, String, u64)> = None;
    let mut evaluations = 0;
    for seed in args.seed..args.seed + args.starts {
        let (trained, how) = start(seed)?;
        evaluations += trained.phases.iter().map(|p| p.evaluations).sum::<usize>();
        tracing::info!(seed, bound = trained.bound, "start done");
        if best.as_ref().is_none_or(|b| trained.bound > b.0.bound) {
            best = Some((trained, how, seed));
        }
    }
    let Some((mut trained, how, seed)) = best else {
        bail!("no start was trained");
    };
    let header = header_for(&mut trained, &config, how, seed, &demo.joint_names)?;
    let shared = match header.ard.as_slice() {
        [joints, tilt] => factorize_space(joints, tilt, ARD_THRESHOLD).0,
        _ => Vec::new(),
    };
    file::write(&args.output, header, trained.model.params())?;
    println!(
        "wrote {}: bound {:.3} (seed {seed}), {evaluations} evaluations in {:.1} s",
        args.output.display(),
        trained.bound,
        started.elapsed().as_secs_f64()
    );
    if shared.is_empty() {
        // A local optimum the recipe reaches from some starts: the tilt got a latent dim of
        // its own, and the `paper` inferencer, which matches in the shared dims, predicts ~0.
        tracing::warn!(
            seed,
            "no latent dim is shared by the joints and the tilt (`dressflow model show {}`): the `paper` inferencer will not move the chair; train from more starts (`--starts 6`) or other seeds",
            args.output.display()
        );
    }
    Ok(())
}

fn header_for(
    trained: &mut Trained,
    config: &TrainConfig,
    init: String,
    seed: u64,
    joint_names: &[String],
) -> Result<Header> {
    let model = &trained.model;
    let ys: Vec<&Matrix> = model.params().views.iter().map(|v| &v.y).collect();
    let ard = (0..model.num_views())
        .map(|v| model.input_sensitivity(v))
        .collect::<Result<Vec<_>, _>>()?;
    Ok(Header {
        format: String::new(),
        format_version: 0,
        written_by: format!("dressflow-mrd {}", env!("CARGO_PKG_VERSION")),
        config: config.clone(),
        init,
        seed,
        data_hash: file::data_hash(&ys),
        rows: model.params().num_data(),
        joint_names: joint_names.to_vec(),
        bound: trained.bound,
        ard,
        phases: trained.phases.clone(),
        body_bytes: 0,
        body_hash: String::new(),
    })
}

/// A loaded model and its header.
fn open_model(path: &Path) -> Result<(Header, Mrd)> {
    let (header, params) = file::read(path)?;
    let model =
        Mrd::new(params).with_context(|| format!("{} holds an invalid model", path.display()))?;
    Ok((header, model))
}

pub fn infer(args: InferArgs) -> Result<()> {
    let (_, mut model) = open_model(&args.model)?;
    let (joints, _) = load_joints(&args.joints)?;
    let source_dims = model.params().views[0].y.cols();
    ensure!(
        joints.cols() == source_dims,
        "{} has {} joint columns but the model was trained on {source_dims}",
        args.joints.display(),
        joints.cols()
    );
    let predictor = CrossView::new(&mut model, 0, 1, args.threshold)?;
    let mut out = std::io::stdout().lock();
    writeln!(out, "row,whill_mean,whill_variance")?;
    for i in 0..joints.rows() {
        let (mean, variance) = predict_tilt(&predictor, args.method, joints.row(i))?;
        writeln!(out, "{i},{mean},{variance}")?;
    }
    Ok(())
}

/// (mean, variance) of the tilt that `method` predicts from one row of joints: what `infer`
/// prints, and what `report` draws.
pub(crate) fn predict_tilt(
    predictor: &CrossView,
    method: PredictionMethod,
    joints: &[f64],
) -> Result<(f64, f64)> {
    match method {
        PredictionMethod::Paper => {
            let p = predictor.paper(joints)?;
            Ok((average(&p.mean), p.variance))
        }
        PredictionMethod::Nn => {
            let row = predictor.nn(joints)?.train_row;
            let pred = predictor.at_train_row(row)?;
            Ok((average(pred.mean.row(0)), pred.variance.get(0, 0)))
        }
        PredictionMethod::Teleop => {
            bail!("method `teleop` is a person's input (the teleop operator), not a model: use `paper` or `nn`")
        }
    }
}

/// The WHILL view is the one column tiled; its prediction is the average of the copies.
pub(crate) fn average(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

pub fn model(args: ModelArgs) -> Result<()> {
    let ModelCommand::Show(args) = args.command;
    let (header, model) = open_model(&args.file)?;
    let ard = (0..model.num_views())
        .map(|v| model.input_sensitivity(v))
        .collect::<Result<Vec<_>, _>>()?;
    let normalised: Vec<Vec<f64>> = ard
        .iter()
        .map(|s| {
            let max = s.iter().cloned().fold(f64::MIN, f64::max);
            s.iter().map(|v| v / max).collect()
        })
        .collect();
    ensure!(
        ard.len() == 2,
        "the shared/private split is defined for two views, this model has {}",
        ard.len()
    );
    let (shared, private0, private1) = factorize_space(&ard[0], &ard[1], args.threshold);
    if args.json {
        let json = serde_json::json!({
            "bound": header.bound,
            "ard": normalised,
            "threshold": args.threshold,
            "shared_dims": shared,
            "private_dims": [private0, private1],
        });
        println!("{json}");
        return Ok(());
    }
    println!(
        "model {} ({}, format {})",
        args.file.display(),
        header.written_by,
        header.format_version
    );
    println!("bound        {:.3}", header.bound);
    println!("data         {} rows, {}", header.rows, header.data_hash);
    println!("started from {}", header.init);
    // How the phases evaluated a view whose kernel and noise they fixed (and so what their
    // bounds below mean).
    let views = match header.config.fixed_views {
        FixedViews::Refreshed => "refreshed at every evaluation",
        FixedViews::Frozen => "frozen as GPy holds them",
    };
    println!("fixed views  {views}");
    for p in &header.phases {
        println!(
            "phase        {:<12} {:>4} evaluations  bound {:>12.3}  {:?}",
            p.name, p.evaluations, p.bound_after, p.stop
        );
    }
    println!(
        "ARD weights sf2/l^2, max-normalised (threshold {}):",
        args.threshold
    );
    for (name, w) in ["joints", "whill"].iter().zip(&normalised) {
        let cells: Vec<String> = w.iter().map(|v| format!("{v:.3}")).collect();
        println!("  {name:<7} {}", cells.join(" "));
    }
    println!("shared dims  {shared:?}");
    println!("private dims joints {private0:?}, whill {private1:?}");
    Ok(())
}
