//! Results of a benchmark and the leaderboard made from them.
//!
//! A benchmark folder holds `plan.json` ([`Plan`]: the scenes, configurations and tolerances
//! of the manifest it ran) and one `results/<scene>__<config>.json` ([`PairResult`]) per
//! (scene, configuration). The leaderboard ([`Leaderboard`]) lists the configurations the way
//! the ETH3D website lists methods: ranked by the mean over the scenes of the F1 score at one
//! tolerance, with F1, accuracy and completeness at every tolerance, per scene and averaged,
//! and the time and CPU time per scene.
//!
//! Everything but `time_s` and `cpu_s` is a deterministic function of the inputs: the same
//! manifest run in one process or in any number of shards gives the same scores, to the bit,
//! and the CSV keeps the two timing columns last so that a comparison can drop them.

use crate::error::{BenchError, Result};
use serde::{Deserialize, Serialize};
use std::collections::{BTreeMap, HashMap};
use std::fmt::Write as _;
use std::path::Path;

/// `format` of a result file.
pub const RESULT_FORMAT: &str = "retrofit-bench-result/1";
/// `format` of a plan file.
pub const PLAN_FORMAT: &str = "retrofit-bench-plan/1";
/// The name the CSV and the JSON give the mean over the scenes (scene names cannot hold
/// parentheses, so it cannot clash).
pub const MEAN: &str = "(mean)";

/// The result of one (scene, configuration): ETH3D scores at each tolerance, time, CPU.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PairResult {
    pub format: String,
    pub scene: String,
    pub config: String,
    /// [`crate::Manifest::fingerprint`] of the pair when it ran.
    pub fingerprint: String,
    pub tolerances: Vec<f64>,
    pub f1: Vec<f64>,
    pub accuracy: Vec<f64>,
    pub completeness: Vec<f64>,
    pub num_recon_points: usize,
    pub num_gt_points: usize,
    /// Wall time of the reconstruction and the evaluation, in seconds.
    pub time_s: f64,
    pub reconstruct_s: f64,
    pub eval_s: f64,
    /// CPU time (user + system, all threads) of the pair, where `/proc` has it.
    pub cpu_s: Option<f64>,
    /// The shard that ran it (`I/N`) and where.
    pub shard: String,
    pub host: Option<String>,
    /// The configuration's options, as command-line flags.
    pub options: Vec<String>,
}

impl PairResult {
    /// Parse and check a result file's text (`path` for messages).
    pub fn from_json(text: &str, path: &Path) -> Result<Self> {
        let bad = |message: String| BenchError::Result {
            path: path.to_path_buf(),
            message,
        };
        let r: Self = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
        if r.format != RESULT_FORMAT {
            return Err(bad(format!(
                "format {:?}, expected {RESULT_FORMAT:?}",
                r.format
            )));
        }
        let n = r.tolerances.len();
        if n == 0 || r.f1.len() != n || r.accuracy.len() != n || r.completeness.len() != n {
            return Err(bad(format!(
                "{n} tolerances but {} F1, {} accuracy and {} completeness values",
                r.f1.len(),
                r.accuracy.len(),
                r.completeness.len()
            )));
        }
        let score_ok = |x: &f64| x.is_finite() && (0.0..=1.0).contains(x);
        if !r
            .f1
            .iter()
            .chain(&r.accuracy)
            .chain(&r.completeness)
            .all(score_ok)
        {
            return Err(bad("a score outside [0, 1]".into()));
        }
        Ok(r)
    }

    /// `<scene>__<config>`.
    pub fn key(&self) -> String {
        crate::manifest::pair_key(&self.scene, &self.config)
    }
}

/// What a benchmark folder is expected to hold: written by every shard (the same content), read
/// by the merge.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plan {
    pub format: String,
    pub manifest: String,
    pub scenes: Vec<String>,
    pub configs: Vec<String>,
    pub tolerances: Vec<f64>,
    pub rank_tolerance: f64,
    /// Fingerprint of every pair, by `<scene>__<config>`.
    pub fingerprints: BTreeMap<String, String>,
}

impl Plan {
    /// The plan of a manifest.
    pub fn of(m: &crate::Manifest) -> Self {
        let mut fingerprints = BTreeMap::new();
        for (s, c) in m.pairs() {
            fingerprints.insert(
                crate::manifest::pair_key(&m.scenes[s].name, &m.configs[c].name),
                m.fingerprint(s, c),
            );
        }
        Self {
            format: PLAN_FORMAT.into(),
            manifest: m.path.display().to_string(),
            scenes: m.scenes.iter().map(|s| s.name.clone()).collect(),
            configs: m.configs.iter().map(|c| c.name.clone()).collect(),
            tolerances: m.tolerances.clone(),
            rank_tolerance: m.rank_tolerance,
            fingerprints,
        }
    }

    /// Parse a plan file's text (`path` for messages).
    pub fn from_json(text: &str, path: &Path) -> Result<Self> {
        let bad = |message: String| BenchError::Result {
            path: path.to_path_buf(),
            message,
        };
        let p: Self = serde_json::from_str(text).map_err(|e| bad(e.to_string()))?;
        if p.format != PLAN_FORMAT {
            return Err(bad(format!(
                "format {:?}, expected {PLAN_FORMAT:?}",
                p.format
            )));
        }
        Ok(p)
    }
}

/// Scores of one configuration on one scene, or their mean over the scenes.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Scores {
    pub f1: Vec<f64>,
    pub accuracy: Vec<f64>,
    pub completeness: Vec<f64>,
    /// Points of the reconstruction (the mean's is the mean, rounded down).
    pub num_recon_points: usize,
    pub time_s: f64,
    pub cpu_s: Option<f64>,
}

/// One configuration's line.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Row {
    /// 1-based.
    pub rank: usize,
    pub config: String,
    /// Mean over the scenes.
    pub mean: Scores,
    /// Per scene, in the plan's scene order.
    pub scenes: Vec<Scores>,
}

/// The leaderboard of a benchmark folder.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Leaderboard {
    pub tolerances: Vec<f64>,
    pub rank_tolerance: f64,
    pub scenes: Vec<String>,
    /// Best first.
    pub rows: Vec<Row>,
}

impl Leaderboard {
    /// The leaderboard of `plan` from its results (any order). Every pair of the plan needs a
    /// result with its fingerprint; results outside the plan are ignored (the caller may warn).
    /// `rank_tolerance` overrides the plan's.
    pub fn build(plan: &Plan, results: &[PairResult], rank_tolerance: Option<f64>) -> Result<Self> {
        let rank_tolerance = rank_tolerance.unwrap_or(plan.rank_tolerance);
        let rank_at = plan
            .tolerances
            .iter()
            .position(|t| *t == rank_tolerance)
            .ok_or_else(|| {
                BenchError::Leaderboard(format!(
                    "the ranking tolerance {rank_tolerance} is not one of the tolerances {:?}",
                    plan.tolerances
                ))
            })?;
        let by_key: HashMap<String, &PairResult> = results.iter().map(|r| (r.key(), r)).collect();
        let mut missing = Vec::new();
        let mut stale = Vec::new();
        for (key, fp) in &plan.fingerprints {
            match by_key.get(key) {
                None => missing.push(key.clone()),
                Some(r) if r.fingerprint != *fp || r.tolerances != plan.tolerances => {
                    stale.push(key.clone());
                }
                Some(_) => {}
            }
        }
        if !missing.is_empty() || !stale.is_empty() {
            let mut msg = String::new();
            if !missing.is_empty() {
                let _ = write!(
                    msg,
                    "{} of {} results missing: {}",
                    missing.len(),
                    plan.fingerprints.len(),
                    missing.join(", ")
                );
            }
            if !stale.is_empty() {
                if !msg.is_empty() {
                    msg.push_str("; ");
                }
                let _ = write!(
                    msg,
                    "{} results are from another manifest (fingerprint or tolerances differ): {}",
                    stale.len(),
                    stale.join(", ")
                );
            }
            return Err(BenchError::Leaderboard(msg));
        }
        let nt = plan.tolerances.len();
        let mut rows = Vec::with_capacity(plan.configs.len());
        for config in &plan.configs {
            let scenes: Vec<Scores> = plan
                .scenes
                .iter()
                .map(|scene| {
                    let r = by_key[&crate::manifest::pair_key(scene, config)];
                    Scores {
                        f1: r.f1.clone(),
                        accuracy: r.accuracy.clone(),
                        completeness: r.completeness.clone(),
                        num_recon_points: r.num_recon_points,
                        time_s: r.time_s,
                        cpu_s: r.cpu_s,
                    }
                })
                .collect();
            let n = scenes.len() as f64;
            let mean_of = |f: &dyn Fn(&Scores) -> &Vec<f64>| -> Vec<f64> {
                (0..nt)
                    .map(|i| scenes.iter().map(|s| f(s)[i]).sum::<f64>() / n)
                    .collect()
            };
            let mean = Scores {
                f1: mean_of(&|s| &s.f1),
                accuracy: mean_of(&|s| &s.accuracy),
                completeness: mean_of(&|s| &s.completeness),
                num_recon_points: scenes.iter().map(|s| s.num_recon_points).sum::<usize>()
                    / scenes.len().max(1),
                time_s: scenes.iter().map(|s| s.time_s).sum::<f64>() / n,
                cpu_s: scenes
                    .iter()
                    .map(|s| s.cpu_s)
                    .sum::<Option<f64>>()
                    .map(|c| c / n),
            };
            rows.push(Row {
                rank: 0,
                config: config.clone(),
                mean,
                scenes,
            });
        }
        rows.sort_by(|a, b| {
            b.mean.f1[rank_at]
                .total_cmp(&a.mean.f1[rank_at])
                .then_with(|| a.config.cmp(&b.config))
        });
        for (i, r) in rows.iter_mut().enumerate() {
            r.rank = i + 1;
        }
        Ok(Self {
            tolerances: plan.tolerances.clone(),
            rank_tolerance,
            scenes: plan.scenes.clone(),
            rows,
        })
    }

    /// For people: one table per tolerance (the ranking tolerance first), scores in percent as
    /// on the ETH3D website; per scene `F1 (accuracy / completeness)`.
    pub fn markdown(&self) -> String {
        let pct = |x: f64| format!("{:.2}", 100.0 * x);
        let secs = |x: f64| format!("{x:.1}");
        let mut s = String::new();
        let _ = writeln!(s, "# Benchmark leaderboard\n");
        let _ = writeln!(
            s,
            "{} scene{} ({}) × {} configuration{}, ranked by the mean F1 over the scenes at {} m. \
             Scores in %; per scene: F1 (accuracy / completeness). Time and CPU are per scene \
             (mean), reconstruction and evaluation together.\n",
            self.scenes.len(),
            if self.scenes.len() == 1 { "" } else { "s" },
            self.scenes.join(", "),
            self.rows.len(),
            if self.rows.len() == 1 { "" } else { "s" },
            self.rank_tolerance
        );
        let mut order: Vec<usize> = (0..self.tolerances.len()).collect();
        order.sort_by_key(|&i| self.tolerances[i] != self.rank_tolerance);
        for i in order {
            let t = self.tolerances[i];
            let what = if t == self.rank_tolerance {
                " (ranking)"
            } else {
                ""
            };
            let _ = writeln!(s, "## Tolerance {t} m{what}\n");
            let mut header = String::from("| # | configuration | F1 | accuracy | completeness |");
            let mut rule = String::from("|--:|:--|--:|--:|--:|");
            for scene in &self.scenes {
                let _ = write!(header, " {scene} |");
                rule.push_str("--:|");
            }
            header.push_str(" time (s) | CPU (s) |");
            rule.push_str("--:|--:|");
            let _ = writeln!(s, "{header}\n{rule}");
            for r in &self.rows {
                let mut line = format!(
                    "| {} | {} | {} | {} | {} |",
                    r.rank,
                    r.config,
                    pct(r.mean.f1[i]),
                    pct(r.mean.accuracy[i]),
                    pct(r.mean.completeness[i])
                );
                for sc in &r.scenes {
                    let _ = write!(
                        line,
                        " {} ({} / {}) |",
                        pct(sc.f1[i]),
                        pct(sc.accuracy[i]),
                        pct(sc.completeness[i])
                    );
                }
                let _ = write!(
                    line,
                    " {} | {} |",
                    secs(r.mean.time_s),
                    r.mean.cpu_s.map_or_else(|| "–".into(), secs)
                );
                let _ = writeln!(s, "{line}");
            }
            s.push('\n');
        }
        s
    }

    /// For machines: one line per (configuration, scene or `(mean)`, tolerance), ranking order,
    /// the mean first; numbers as the shortest text that reads back to the same `f64`. The
    /// columns after `completeness` (points, time, CPU) are last; all but `time_s` and `cpu_s`
    /// are deterministic.
    pub fn csv(&self) -> String {
        let mut s = String::from(
            "rank,config,scene,tolerance_m,f1,accuracy,completeness,recon_points,time_s,cpu_s\n",
        );
        for r in &self.rows {
            let all = std::iter::once((MEAN, &r.mean))
                .chain(self.scenes.iter().map(String::as_str).zip(&r.scenes));
            for (scene, sc) in all {
                for (i, t) in self.tolerances.iter().enumerate() {
                    let _ = writeln!(
                        s,
                        "{},{},{},{},{},{},{},{},{},{}",
                        r.rank,
                        r.config,
                        scene,
                        t,
                        sc.f1[i],
                        sc.accuracy[i],
                        sc.completeness[i],
                        sc.num_recon_points,
                        sc.time_s,
                        sc.cpu_s.map_or_else(String::new, |c| c.to_string())
                    );
                }
            }
        }
        s
    }

    /// The leaderboard as JSON (`rows` best first, `scenes` per row in `scenes` order).
    pub fn json(&self) -> serde_json::Value {
        serde_json::to_value(self).unwrap_or(serde_json::Value::Null)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::Manifest;

    fn manifest() -> Manifest {
        Manifest::parse(
            "tolerances = [0.01, 0.02]\n\
             [[scene]]\npath = \"s/a\"\n[[scene]]\npath = \"s/b\"\n\
             [[config]]\nname = \"x\"\nfraction = 0.1\n[[config]]\nname = \"y\"\n",
            Path::new("M.toml"),
        )
        .unwrap()
    }

    fn result(m: &Manifest, s: usize, c: usize, f1: [f64; 2], time: f64) -> PairResult {
        PairResult {
            format: RESULT_FORMAT.into(),
            scene: m.scenes[s].name.clone(),
            config: m.configs[c].name.clone(),
            fingerprint: m.fingerprint(s, c),
            tolerances: m.tolerances.clone(),
            f1: f1.to_vec(),
            accuracy: vec![0.5, 0.75],
            completeness: vec![0.25, 1.0],
            num_recon_points: 100 + s,
            num_gt_points: 1000,
            time_s: time,
            reconstruct_s: time,
            eval_s: 0.0,
            cpu_s: Some(2.0 * time),
            shard: "0/1".into(),
            host: None,
            options: vec![],
        }
    }

    fn results(m: &Manifest) -> Vec<PairResult> {
        vec![
            result(m, 0, 0, [0.5, 0.25], 1.0),
            result(m, 1, 0, [0.25, 0.5], 3.0),
            result(m, 0, 1, [0.75, 0.5], 1.0),
            result(m, 1, 1, [0.5, 0.125], 1.0),
        ]
    }

    #[test]
    fn ranks_by_the_mean_f1_at_the_chosen_tolerance() {
        let m = manifest();
        let plan = Plan::of(&m);
        let lb = Leaderboard::build(&plan, &results(&m), None).unwrap();
        assert_eq!(lb.rank_tolerance, 0.02);
        // at 0.02: x = (0.25 + 0.5)/2 = 0.375, y = (0.5 + 0.125)/2 = 0.3125
        assert_eq!(lb.rows[0].config, "x");
        assert_eq!(lb.rows[0].mean.f1, vec![0.375, 0.375]);
        assert_eq!(lb.rows[1].mean.f1, vec![0.625, 0.3125]);
        assert_eq!(lb.rows[0].mean.time_s, 2.0);
        assert_eq!(lb.rows[0].mean.cpu_s, Some(4.0));
        assert_eq!(lb.rows[0].mean.num_recon_points, 100);
        // at 0.01 y wins
        let lb1 = Leaderboard::build(&plan, &results(&m), Some(0.01)).unwrap();
        assert_eq!(lb1.rows[0].config, "y");
        assert_eq!((lb1.rows[0].rank, lb1.rows[1].rank), (1, 2));
        assert!(Leaderboard::build(&plan, &results(&m), Some(0.05)).is_err());
        // the order of the results does not matter
        let mut rev = results(&m);
        rev.reverse();
        assert_eq!(Leaderboard::build(&plan, &rev, None).unwrap(), lb);
    }

    #[test]
    fn tables_hold_every_value() {
        let m = manifest();
        let lb = Leaderboard::build(&Plan::of(&m), &results(&m), None).unwrap();
        let md = lb.markdown();
        assert!(md.contains("## Tolerance 0.02 m (ranking)"), "{md}");
        assert!(md.find("0.02 m (ranking)") < md.find("## Tolerance 0.01 m"));
        assert!(md.contains(
            "| # | configuration | F1 | accuracy | completeness | a | b | time (s) | CPU (s) |"
        ));
        assert!(
            md.contains("| 1 | x | 37.50 | 75.00 | 100.00 | 25.00 (75.00 / 100.00) | 50.00 (75.00 / 100.00) | 2.0 | 4.0 |"),
            "{md}"
        );
        let csv = lb.csv();
        let lines: Vec<&str> = csv.lines().collect();
        // header + 2 configs × (mean + 2 scenes) × 2 tolerances
        assert_eq!(lines.len(), 1 + 2 * 3 * 2);
        assert_eq!(lines[1], "1,x,(mean),0.01,0.375,0.5,0.25,100,2,4");
        assert_eq!(lines[4], "1,x,a,0.02,0.25,0.75,1,100,1,2");
        let json = lb.json();
        assert_eq!(json["rows"][1]["config"], "y");
        assert_eq!(json["rows"][1]["scenes"][1]["f1"][1], 0.125);
    }

    #[test]
    fn missing_and_stale_results_are_listed() {
        let m = manifest();
        let plan = Plan::of(&m);
        let mut rs = results(&m);
        rs.remove(1);
        rs[0].fingerprint = "0".repeat(16);
        let e = Leaderboard::build(&plan, &rs, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("1 of 4 results missing: b__x"), "{e}");
        assert!(e.contains("another manifest") && e.contains("a__x"), "{e}");
    }

    #[test]
    fn result_files_are_checked() {
        let m = manifest();
        let r = result(&m, 0, 0, [0.5, 0.25], 1.0);
        let text = serde_json::to_string(&r).unwrap();
        let p = Path::new("r.json");
        assert_eq!(PairResult::from_json(&text, p).unwrap(), r);
        let mut bad = r.clone();
        bad.f1.pop();
        let e = PairResult::from_json(&serde_json::to_string(&bad).unwrap(), p).unwrap_err();
        assert!(
            e.to_string().starts_with("r.json: 2 tolerances but 1 F1"),
            "{e}"
        );
        let mut bad = r.clone();
        bad.accuracy[0] = 1.5;
        assert!(PairResult::from_json(&serde_json::to_string(&bad).unwrap(), p).is_err());
        assert!(PairResult::from_json("{\"format\": 1", p).is_err());
        let plan = Plan::of(&m);
        let text = serde_json::to_string(&plan).unwrap();
        assert_eq!(Plan::from_json(&text, p).unwrap(), plan);
        assert!(Plan::from_json(&text.replace("plan/1", "plan/9"), p).is_err());
    }
}
