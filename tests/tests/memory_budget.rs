//! The memory budget of `reconstruct` (issue 14): a view that cannot be worked within
//! `--max-memory-gib` is refused before any work, naming the view and the estimate; a budget it
//! fits gives the same cloud as the default.

mod common;
use common::{retrofit, stderr};

#[test]
fn a_view_over_the_budget_is_refused_before_any_work_and_a_fitting_one_changes_nothing() {
    let dir = common::scratch().join("memory-budget");
    let _ = std::fs::remove_dir_all(&dir);
    let scene = common::synth(&dir.join("scene"), "thin", (96, 64), 3, 5);
    let run = |out: &str, extra: &[&str]| {
        retrofit()
            .args(["-q", "reconstruct"])
            .arg(&scene)
            .arg("--out")
            .arg(dir.join(out))
            .args(["--backbone-resolution", "64", "--num-depths", "16"])
            .args(extra)
            .output()
            .expect("runs")
    };
    // the base alone (40 MiB in the model) is over 1 MiB
    let o = run("tiny.ply", &["--max-memory-gib", "0.001"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    let err = stderr(&o);
    assert!(
        err.contains("needs about") && err.contains("96x64"),
        "{err}"
    );
    assert!(err.contains("--max-memory-gib"), "{err}");
    assert!(!dir.join("tiny.ply").exists(), "nothing is written");
    assert!(
        !std::fs::read_dir(&dir).expect("dir").any(|e| e
            .expect("entry")
            .file_name()
            .to_string_lossy()
            .contains("retrofit-depth")),
        "no depth folder is left behind"
    );
    // a bad value is a usage error
    let o = run("bad.ply", &["--max-memory-gib", "-3"]);
    assert_eq!(o.status.code(), Some(1), "{}", stderr(&o));
    // a budget the views fit: the same bits as the default
    let a = run("default.ply", &[]);
    assert!(a.status.success(), "{}", stderr(&a));
    let b = run("budget.ply", &["--max-memory", "2"]);
    assert!(b.status.success(), "{}", stderr(&b));
    let read = |n: &str| std::fs::read(dir.join(n)).expect("cloud");
    assert_eq!(read("default.ply"), read("budget.ply"));
    let _ = std::fs::remove_dir_all(&dir);
}
