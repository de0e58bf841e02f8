//! `retrofit bench MANIFEST.toml --out DIR [--shard I/N|auto]` and `retrofit bench merge DIR`.
//!
//! `bench` runs its share of the manifest's (scene, configuration) pairs: each is reconstructed
//! in-process with the configuration's options (as `retrofit reconstruct` would, the cloud kept in
//! `DIR/clouds/<scene>__<config>.ply`) and scored with `retrofit eval`'s ETH3D code
//! ([`super::eval::eth3d_on_points`]); the result goes to `DIR/results/<scene>__<config>.json`,
//! written atomically. A pair whose result is already there, valid and made from the same
//! inputs (its fingerprint) is skipped, so a run that stopped can be started again. Shards split
//! the pairs by [`retrofit_bench::assign`], weighted by the scene's pixel count (views × pixels).
//! The whole manifest (every scene opened, every option parsed) is checked before any work;
//! errors name the manifest's line.
//!
//! `bench merge DIR` reads `DIR/plan.json` (written by shard 0) and the results and writes the
//! leaderboard: `leaderboard.md`, `.csv` and `.json`.

use super::reconstruct::reconstruct_scene;
use super::{Context, out, print_json};
use crate::args::PipelineArgs;
use crate::exit::{BadInput, WithCode};
use anyhow::{Context as _, Result};
use clap::{CommandFactory as _, FromArgMatches as _};
use retrofit_bench::{
    ConfigEntry, Item, Leaderboard, Manifest, OptionValue, PairResult, Plan, RESULT_FORMAT, Shard,
    ShardSpec, pair_key,
};
use serde_json::json;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Debug, clap::Args)]
#[command(args_conflicts_with_subcommands = true, subcommand_negates_reqs = true)]
pub struct Args {
    #[command(subcommand)]
    pub command: Option<Sub>,
    #[command(flatten)]
    pub run: RunArgs,
}

#[derive(Debug, clap::Subcommand)]
pub enum Sub {
    /// Write the leaderboard of a benchmark folder: leaderboard.md, .csv and .json.
    Merge(MergeArgs),
}

#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// The benchmark manifest: [[scene]] and [[config]] tables (see the README).
    #[arg(required = true)]
    pub manifest: Option<PathBuf>,
    /// The benchmark folder (plan.json, results/, clouds/), shared by every shard.
    #[arg(long, required = true)]
    pub out: Option<PathBuf>,
    /// This process's share: I/N (0-based index I of N shards), or auto (a Slurm array job's or
    /// a Kubernetes Indexed Job's index and count).
    #[arg(long, default_value = "0/1")]
    pub shard: String,
    /// The number of shards, for --shard auto in a Kubernetes Indexed Job (its completions).
    #[arg(long)]
    pub shard_count: Option<usize>,
}

/// The leaderboard as a report page: a summary row per configuration (rank, mean F1 at the
/// ranking tolerance, time), its mean curves against tolerance, and per-scene F1 in the summary.
fn leaderboard_report(lb: &Leaderboard) -> retrofit_viz::report::Report {
    let at = rank_index(&lb.tolerances, lb.rank_tolerance);
    let f1s = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:.3}"))
            .collect::<Vec<_>>()
            .join(" / ")
    };
    let tols = lb
        .tolerances
        .iter()
        .map(|t| format!("{t}"))
        .collect::<Vec<_>>()
        .join(" / ");
    let mut summary = vec![
        ("scenes".to_string(), lb.scenes.join(", ")),
        ("tolerances (m)".to_string(), tols),
        (
            "ranked by".to_string(),
            format!("mean F1 at {} m over the scenes", lb.rank_tolerance),
        ),
    ];
    let mut curves = Vec::new();
    for row in &lb.rows {
        summary.push((
            format!("#{} {}", row.rank, row.config),
            format!(
                "mean F1 {:.3} at {} m; F1 {}; {:.1} s per scene",
                row.mean.f1.get(at).copied().unwrap_or(f64::NAN),
                lb.rank_tolerance,
                f1s(&row.mean.f1),
                row.mean.time_s
            ),
        ));
        for (scene, s) in lb.scenes.iter().zip(&row.scenes) {
            summary.push((
                format!("  {} on {scene}", row.config),
                format!(
                    "F1 {} (accuracy {}, completeness {})",
                    f1s(&s.f1),
                    f1s(&s.accuracy),
                    f1s(&s.completeness)
                ),
            ));
        }
        curves.push(retrofit_viz::plot::Curves {
            title: format!(
                "#{} {} (mean over {} scenes)",
                row.rank,
                row.config,
                lb.scenes.len()
            ),
            tolerances: lb.tolerances.clone(),
            precision: row.mean.accuracy.clone(),
            recall: row.mean.completeness.clone(),
            f1: row.mean.f1.clone(),
        });
    }
    retrofit_viz::report::Report {
        title: "retrofit bench: leaderboard".to_string(),
        summary,
        curves,
        ..Default::default()
    }
}

#[derive(Debug, clap::Args)]
pub struct MergeArgs {
    /// The benchmark folder.
    pub dir: PathBuf,
    /// Rank by the mean F1 at this tolerance, in metres (default: the manifest's rank-tolerance).
    #[arg(long)]
    pub rank_tolerance: Option<f64>,
    /// Also write the leaderboard as one self-contained HTML page (the ranking, each
    /// configuration's mean accuracy / completeness / F1 against tolerance, per-scene F1).
    #[arg(long, value_name = "FILE.html")]
    pub report: Option<PathBuf>,
}

/// A configuration's options, parsed as `retrofit reconstruct` parses its flags.
#[derive(Debug, clap::Parser)]
#[command(name = "config", no_binary_name = true)]
struct ConfigCli {
    #[command(flatten)]
    opts: PipelineArgs,
}

/// Options a configuration may not set: they would write per-view files into one folder for
/// every pair.
const REFUSED: [&str; 1] = ["dump"];
/// Options whose value is a path: relative to the manifest's folder.
const PATHS: [&str; 2] = ["model", "weights"];

pub fn run(ctx: &Context, args: Args) -> Result<()> {
    match args.command {
        Some(Sub::Merge(m)) => merge(ctx, &m),
        None => bench(ctx, &args.run),
    }
}

fn bad_input(e: impl std::error::Error + Send + Sync + 'static) -> anyhow::Error {
    anyhow::Error::new(e).context(WithCode(crate::exit::BAD_INPUT))
}

/// One checked pair of the manifest.
struct Pair {
    scene: usize,
    config: usize,
    key: String,
    fingerprint: String,
}

/// A scene, opened and checked.
struct CheckedScene {
    gt: PathBuf,
    /// Total pixels over its views.
    pixels: u64,
}

fn bench(ctx: &Context, args: &RunArgs) -> Result<()> {
    let (Some(manifest_path), Some(dir)) = (&args.manifest, &args.out) else {
        return Err(BadInput("bench needs MANIFEST.toml and --out DIR".into()).into());
    };
    // the shard first: it is the cheapest to get wrong
    let spec: ShardSpec = args.shard.parse().map_err(bad_input)?;
    let env: retrofit_bench::Env = std::env::vars().collect();
    let (shard, source) = spec.resolve(&env, args.shard_count).map_err(bad_input)?;

    let text = std::fs::read_to_string(manifest_path)
        .map_err(|e| BadInput(format!("{}: {e}", manifest_path.display())))?;
    let manifest = Manifest::parse(&text, manifest_path).map_err(bad_input)?;
    let configs: Vec<PipelineArgs> = manifest
        .configs
        .iter()
        .map(|c| config_args(&manifest, c))
        .collect::<Result<_>>()?;
    let scenes: Vec<CheckedScene> = (0..manifest.scenes.len())
        .map(|s| check_scene(&manifest, s))
        .collect::<Result<_>>()?;

    let pairs: Vec<Pair> = manifest
        .pairs()
        .into_iter()
        .map(|(s, c)| Pair {
            scene: s,
            config: c,
            key: pair_key(&manifest.scenes[s].name, &manifest.configs[c].name),
            fingerprint: manifest.fingerprint(s, c),
        })
        .collect();
    let items: Vec<Item> = pairs
        .iter()
        .map(|p| Item::new(p.key.clone(), scenes[p.scene].pixels))
        .collect();
    let mine = retrofit_bench::items_of(&items, shard.index(), shard.count())?;
    tracing::info!(
        "shard {shard} ({source}): {} of {} (scene, configuration) pairs",
        mine.len(),
        pairs.len()
    );

    let results_dir = dir.join("results");
    let clouds_dir = dir.join("clouds");
    for d in [&results_dir, &clouds_dir] {
        std::fs::create_dir_all(d).with_context(|| format!("creating {}", d.display()))?;
    }
    if shard.index() == 0 {
        // Shard 0 alone writes the plan, so that shards starting together on a shared folder
        // never race for it; every shard's plan would be the same.
        let plan = serde_json::to_string_pretty(&Plan::of(&manifest))?;
        retrofit_io::atomic::write_bytes_atomic(&dir.join("plan.json"), plan.as_bytes())?;
    }

    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .ok()
        .map(|h| h.trim().to_string());
    let mut report = Vec::new();
    let mut failed: Vec<(String, anyhow::Error)> = Vec::new();
    for (n, &i) in mine.iter().enumerate() {
        let p = &pairs[i];
        let (scene, config) = (&manifest.scenes[p.scene], &manifest.configs[p.config]);
        let step = format!("[{}/{}] {}", n + 1, mine.len(), p.key);
        let result_path = results_dir.join(format!("{}.json", p.key));
        match finished(&result_path, p) {
            Ok(Some(r)) => {
                tracing::info!(
                    "{step}: finished earlier ({}), skipped",
                    result_path.display()
                );
                report.push(pair_json(&r, "skipped", manifest.rank_tolerance));
                continue;
            }
            Ok(None) => {}
            Err(why) => tracing::warn!("{step}: {why}; running it again"),
        }
        tracing::info!("{step}: reconstructing {}", scene.path.display());
        let run = run_pair(
            &manifest,
            p,
            &configs[p.config],
            &scenes[p.scene],
            &clouds_dir,
            shard,
            host.clone(),
        );
        match run {
            Ok(r) => {
                let text = serde_json::to_string_pretty(&r)?;
                retrofit_io::atomic::write_bytes_atomic(&result_path, text.as_bytes())?;
                let at = rank_index(&r.tolerances, manifest.rank_tolerance);
                tracing::info!(
                    "{step}: F1 {:.4} at {} m in {:.1} s, wrote {}",
                    r.f1[at],
                    r.tolerances[at],
                    r.time_s,
                    result_path.display()
                );
                report.push(pair_json(&r, "ran", manifest.rank_tolerance));
            }
            Err(e) => {
                tracing::error!("{step}: {e:#}");
                report.push(json!({"scene": scene.name, "config": config.name, "status": "failed", "error": format!("{e:#}")}));
                failed.push((p.key.clone(), e));
            }
        }
    }
    if ctx.json {
        print_json(&json!({
            "shard": shard.to_string(),
            "source": source.to_string(),
            "out": dir,
            "pairs": report,
        }))?;
    } else {
        for r in &report {
            out(format!(
                "{:<8} {}__{}",
                r["status"].as_str().unwrap_or(""),
                r["scene"].as_str().unwrap_or(""),
                r["config"].as_str().unwrap_or("")
            ));
        }
    }
    if let Some((_, first)) = failed.into_iter().next() {
        let n = report.iter().filter(|r| r["status"] == "failed").count();
        return Err(first.context(format!(
            "{n} of {} pairs of shard {shard} failed (the first error follows)",
            mine.len()
        )));
    }
    Ok(())
}

fn rank_index(tolerances: &[f64], rank: f64) -> usize {
    tolerances.iter().position(|t| *t == rank).unwrap_or(0)
}

fn pair_json(r: &PairResult, status: &str, rank: f64) -> serde_json::Value {
    let at = rank_index(&r.tolerances, rank);
    json!({
        "scene": r.scene,
        "config": r.config,
        "status": status,
        "tolerance": r.tolerances[at],
        "f1": r.f1[at],
        "time_s": r.time_s,
    })
}

/// A valid result of `p` already in `path`: `Ok(None)` if there is none, `Err(why)` if there is
/// one that cannot be used.
fn finished(path: &Path, p: &Pair) -> Result<Option<PairResult>, String> {
    let text = match std::fs::read_to_string(path) {
        Ok(t) => t,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
        Err(e) => return Err(format!("{}: {e}", path.display())),
    };
    let r = PairResult::from_json(&text, path).map_err(|e| e.to_string())?;
    if r.key() != p.key {
        return Err(format!(
            "{} holds the result of {}",
            path.display(),
            r.key()
        ));
    }
    if r.fingerprint != p.fingerprint {
        return Err(format!(
            "{} was made from other inputs (the manifest changed)",
            path.display()
        ));
    }
    Ok(Some(r))
}

fn run_pair(
    m: &Manifest,
    p: &Pair,
    args: &PipelineArgs,
    checked: &CheckedScene,
    clouds_dir: &Path,
    shard: Shard,
    host: Option<String>,
) -> Result<PairResult> {
    let scene = &m.scenes[p.scene];
    let config = &m.configs[p.config];
    let cloud = clouds_dir.join(format!("{}.ply", p.key));
    let cpu0 = crate::procstat::cpu_s();
    let t0 = Instant::now();
    let (_, rec) = reconstruct_scene(&scene.path, scene.calibration.as_deref(), args, &cloud)?;
    let reconstruct_s = t0.elapsed().as_secs_f64();
    let t1 = Instant::now();
    let eth = super::eval::eth3d_on_points(&rec.cloud.positions, &checked.gt, m.tolerances.clone())
        .with_context(|| format!("evaluating against {}", checked.gt.display()))?;
    let eval_s = t1.elapsed().as_secs_f64();
    let cpu = cpu0.zip(crate::procstat::cpu_s()).map(|(a, b)| b - a);
    Ok(PairResult {
        format: RESULT_FORMAT.into(),
        scene: scene.name.clone(),
        config: config.name.clone(),
        fingerprint: p.fingerprint.clone(),
        tolerances: eth.tolerances.clone(),
        f1: eth.f1.clone(),
        accuracy: eth.accuracy.clone(),
        completeness: eth.completeness.clone(),
        num_recon_points: eth.num_recon_points,
        num_gt_points: eth.num_gt_points,
        time_s: t0.elapsed().as_secs_f64(),
        reconstruct_s,
        eval_s,
        cpu_s: cpu,
        shard: shard.to_string(),
        host,
        options: flags(m, config)?,
    })
}

/// The scene opens, it has GT scans; its pixel count weights its pairs.
fn check_scene(m: &Manifest, s: usize) -> Result<CheckedScene> {
    let e = &m.scenes[s];
    let at = |msg: String| bad_input(m.error(e.line, format!("scene {:?}: {msg}", e.name)));
    let scene = retrofit_io::eth3d::open_scene(&e.path, e.calibration.as_deref())
        .map_err(|err| at(err.to_string()))?;
    let gt = match &e.gt {
        Some(g) => g.clone(),
        None => scene.scan_alignment_path().ok_or_else(|| {
            at(format!(
                "{} has no GT scans (dslr_scan_eval/scan_alignment.mlp); give `gt = \"...mlp\"`",
                e.path.display()
            ))
        })?,
    };
    if !gt.is_file() {
        return Err(at(format!("the GT {} is not a file", gt.display())));
    }
    let mut pixels = 0u64;
    for image in scene.views() {
        let cam = scene.model.camera_of(image).ok_or_else(|| {
            at(format!(
                "{}: camera {} missing",
                image.name, image.camera_id
            ))
        })?;
        pixels += u64::from(cam.width) * u64::from(cam.height);
    }
    Ok(CheckedScene { gt, pixels })
}

/// A configuration's options as `retrofit reconstruct` flags.
fn flags(m: &Manifest, c: &ConfigEntry) -> Result<Vec<String>> {
    Ok(flags_by_option(m, c)?
        .into_iter()
        .filter_map(|(_, a)| a)
        .collect())
}

/// Each option of a configuration with its flag (`None`: a switch set to false), checking the
/// option's name at its line.
fn flags_by_option<'c>(
    m: &Manifest,
    c: &'c ConfigEntry,
) -> Result<Vec<(&'c retrofit_bench::ConfigOption, Option<String>)>> {
    let cmd = ConfigCli::command();
    let mut argv = Vec::new();
    for o in &c.options {
        let at = |msg: String| {
            bad_input(m.error(
                o.line,
                format!("configuration {:?}, option {:?}: {msg}", c.name, o.key),
            ))
        };
        if REFUSED.contains(&o.key.as_str()) {
            return Err(at(
                "not available in a benchmark (it would write every pair's files into one folder)"
                    .into(),
            ));
        }
        let Some(arg) = cmd
            .get_arguments()
            .find(|a| a.get_long() == Some(o.key.as_str()))
        else {
            let mut known: Vec<&str> = cmd
                .get_arguments()
                .filter_map(|a| a.get_long())
                .filter(|l| !REFUSED.contains(l) && *l != "help")
                .collect();
            known.sort_unstable();
            return Err(at(format!(
                "unknown option (the options of `retrofit reconstruct`: {})",
                known.join(", ")
            )));
        };
        if !arg.get_action().takes_values() {
            match o.value {
                OptionValue::Bool(b) => argv.push((o, b.then(|| format!("--{}", o.key)))),
                _ => return Err(at("a switch: true or false".into())),
            }
            continue;
        }
        let value = match (&o.value, PATHS.contains(&o.key.as_str())) {
            (OptionValue::Str(s), true) => {
                let base = m.path.parent().unwrap_or(Path::new(""));
                base.join(s).display().to_string()
            }
            (v, _) => v.to_string(),
        };
        argv.push((o, Some(format!("--{}={value}", o.key))));
    }
    Ok(argv)
}

/// The first line of a clap error, without its `error: `.
fn clap_message(e: &clap::Error) -> String {
    let s = e.render().to_string();
    let first = s.lines().next().unwrap_or_default();
    first.trim_start_matches("error: ").trim().to_string()
}

/// Parse a configuration's options into the reconstruction's arguments, checking each option
/// (its name and value, at its line) and then all of them together (at the name's line).
fn config_args(m: &Manifest, c: &ConfigEntry) -> Result<PipelineArgs> {
    let by_option = flags_by_option(m, c)?;
    // one flag at a time, to name the line of a bad value
    for (o, a) in &by_option {
        let Some(a) = a else { continue };
        if let Err(e) = ConfigCli::command().try_get_matches_from([a]) {
            return Err(bad_input(m.error(
                o.line,
                format!(
                    "configuration {:?}, option {:?}: {}",
                    c.name,
                    o.key,
                    clap_message(&e)
                ),
            )));
        }
    }
    let at_name =
        |msg: String| bad_input(m.error(c.line, format!("configuration {:?}: {msg}", c.name)));
    let argv: Vec<&String> = by_option.iter().filter_map(|(_, a)| a.as_ref()).collect();
    let matches = ConfigCli::command()
        .try_get_matches_from(argv)
        .map_err(|e| at_name(clap_message(&e)))?;
    let cli = ConfigCli::from_arg_matches(&matches).map_err(|e| at_name(clap_message(&e)))?;
    cli.opts
        .to_options()
        .map_err(|e| at_name(format!("{e:#}")))?;
    Ok(cli.opts)
}

fn merge(ctx: &Context, args: &MergeArgs) -> Result<()> {
    let dir = &args.dir;
    if let Some(p) = &args.report {
        retrofit_viz::check_writable(p).map_err(|e| BadInput(e.to_string()))?;
    }
    let plan_path = dir.join("plan.json");
    let text = std::fs::read_to_string(&plan_path).map_err(|e| {
        BadInput(format!(
            "{}: {e} (shard 0 of `retrofit bench` writes it)",
            plan_path.display()
        ))
    })?;
    let plan = Plan::from_json(&text, &plan_path).map_err(bad_input)?;
    let results_dir = dir.join("results");
    let mut results = Vec::new();
    let entries = std::fs::read_dir(&results_dir)
        .map_err(|e| BadInput(format!("{}: {e}", results_dir.display())))?;
    let mut paths: Vec<PathBuf> = entries
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .filter(|p| {
            !p.file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with('.'))
        })
        .collect();
    paths.sort();
    for p in &paths {
        let text =
            std::fs::read_to_string(p).map_err(|e| BadInput(format!("{}: {e}", p.display())))?;
        let r = PairResult::from_json(&text, p).map_err(bad_input)?;
        if !plan.fingerprints.contains_key(&r.key()) {
            tracing::warn!("{}: {} is not in the plan; left out", p.display(), r.key());
            continue;
        }
        results.push(r);
    }
    let lb = Leaderboard::build(&plan, &results, args.rank_tolerance).map_err(bad_input)?;
    let md = lb.markdown();
    let json_text = serde_json::to_string_pretty(&lb.json())?;
    retrofit_io::atomic::write_bytes_atomic(&dir.join("leaderboard.md"), md.as_bytes())?;
    retrofit_io::atomic::write_bytes_atomic(&dir.join("leaderboard.csv"), lb.csv().as_bytes())?;
    retrofit_io::atomic::write_bytes_atomic(&dir.join("leaderboard.json"), json_text.as_bytes())?;
    tracing::info!(
        "wrote {}/leaderboard.md, .csv and .json ({} results)",
        dir.display(),
        results.len()
    );
    if let Some(p) = &args.report {
        retrofit_viz::report::write(p, &leaderboard_report(&lb))?;
        tracing::info!("wrote {}", p.display());
    }
    if ctx.json {
        return print_json(&lb.json());
    }
    out(md.trim_end());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use retrofit_synth::{Preset, SynthOptions};

    /// Three small synthetic scenes × two configurations: the leaderboard of three shards run
    /// one after the other into one folder equals the one-process leaderboard in every
    /// deterministic column, and the clouds are byte-identical.
    #[test]
    fn three_shards_merge_to_the_unsharded_leaderboard() {
        let dir = tempfile::tempdir().expect("tempdir");
        for (seed, preset) in [Preset::ThinStructures, Preset::Boxes, Preset::Planes]
            .into_iter()
            .enumerate()
        {
            let opts = SynthOptions {
                preset,
                width: 240,
                height: 160,
                num_views: 3,
                seed: 11 + seed as u64,
                ..SynthOptions::default()
            };
            let scene = retrofit_synth::generate(&opts).expect("synth");
            retrofit_synth::write_eth3d(&scene, &dir.path().join(preset.name())).expect("write");
        }
        let manifest = dir.path().join("MANIFEST.toml");
        std::fs::write(
            &manifest,
            "tolerances = [0.02, 0.05, 0.1]\n\
             [[scene]]\npath = \"thin\"\n[[scene]]\npath = \"boxes\"\n[[scene]]\npath = \"planes\"\n\
             [[config]]\nname = \"sparse\"\nfraction = 0.2\nbackbone-resolution = 128\nnum-depths = 48\n\
             [[config]]\nname = \"coarse\"\nmode = \"coarse\"\nbackbone-resolution = 128\nnum-depths = 48\n",
        )
        .expect("manifest");
        let ctx = Context { json: false };
        let run = |out: &Path, shard: &str| {
            let args = RunArgs {
                manifest: Some(manifest.clone()),
                out: Some(out.to_path_buf()),
                shard: shard.into(),
                shard_count: None,
            };
            bench(&ctx, &args).expect("bench");
        };
        let (one, three) = (dir.path().join("one"), dir.path().join("three"));
        run(&one, "0/1");
        for i in 0..3 {
            run(&three, &format!("{i}/3"));
        }
        for d in [&one, &three] {
            let args = MergeArgs {
                dir: d.clone(),
                rank_tolerance: None,
                report: None,
            };
            merge(&ctx, &args).expect("merge");
        }
        // every column but the last two (time_s, cpu_s)
        let scores = |d: &Path| -> Vec<String> {
            let csv = std::fs::read_to_string(d.join("leaderboard.csv")).expect("csv");
            csv.lines()
                .map(|l| l.rsplitn(3, ',').nth(2).unwrap_or_default().to_string())
                .collect()
        };
        let (a, b) = (scores(&one), scores(&three));
        assert_eq!(a.len(), 1 + 2 * 4 * 3);
        assert_eq!(
            a[0],
            "rank,config,scene,tolerance_m,f1,accuracy,completeness,recon_points"
        );
        assert_eq!(a, b);
        // real scores, not zeros: the sparse configuration reconstructs the scenes
        let lb: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(three.join("leaderboard.json")).expect("json"),
        )
        .expect("json");
        let best = lb["rows"][0]["mean"]["f1"][2].as_f64().expect("f1");
        assert!(best > 0.3, "mean F1 at 10 cm {best}");
        // the shards shared the work: two pairs each (equal weights)
        let mut shards = std::collections::BTreeMap::new();
        for e in std::fs::read_dir(three.join("results")).expect("results") {
            let text = std::fs::read_to_string(e.expect("entry").path()).expect("read");
            let r: PairResult = serde_json::from_str(&text).expect("result");
            *shards.entry(r.shard).or_insert(0) += 1;
        }
        let expected: std::collections::BTreeMap<String, i32> =
            [("0/3".into(), 2), ("1/3".into(), 2), ("2/3".into(), 2)].into();
        assert_eq!(shards, expected);
        for e in std::fs::read_dir(one.join("clouds")).expect("clouds") {
            let p = e.expect("entry").path();
            let other = three.join("clouds").join(p.file_name().expect("name"));
            assert!(
                std::fs::read(&p).expect("a") == std::fs::read(&other).expect("b"),
                "{} differs",
                p.display()
            );
        }
    }
}
