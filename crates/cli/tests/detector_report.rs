//! `detector eval --report DIR` writes the evaluation's page and its Markdown beside it,
//! `dreamitate view DIR` finds the page, and an existing page is replaced only with
//! --overwrite.

use std::path::Path;
use std::process::{Command, Output};

fn run(args: &[&str], paths: &[(&str, &Path)]) -> Output {
    let mut c = Command::new(env!("CARGO_BIN_EXE_dreamitate"));
    c.args(args);
    for (flag, p) in paths {
        c.arg(flag).arg(p);
    }
    c.output().unwrap()
}

fn ok(out: Output, what: &str) -> String {
    assert!(
        out.status.success(),
        "{what}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn an_evaluation_with_a_report_folder_writes_a_page_that_view_finds() {
    let tmp = tempfile::tempdir().unwrap();
    let t = tmp.path();
    let (bg, bank, model, demo, page_dir) = (
        t.join("bg"),
        t.join("bank"),
        t.join("model"),
        t.join("demo"),
        t.join("eval"),
    );
    let bg_args = ["sim", "background", "--task", "block-on-block"];
    ok(run(&bg_args, &[("--out", &bg)]), "background");
    let bank_args = [
        "bank",
        "create",
        "--background-frame",
        "0",
        "--frames",
        "1,2",
        "--labels",
        "blue_cube,red_cube",
    ];
    ok(
        run(&bank_args, &[("--episode", &bg), ("--out", &bank)]),
        "bank",
    );
    let train = ["detector", "train", "--steps", "2", "--batch", "2"];
    ok(
        run(
            &train,
            &[("--bank", &bank), ("--backgrounds", &bg), ("--out", &model)],
        ),
        "train",
    );
    let demo_args = ["sim", "demo", "--task", "block-on-block", "--fps", "1"];
    ok(run(&demo_args, &[("--out", &demo)]), "demo");
    let eval = ["detector", "eval", "--allow-incomplete"];
    let paths = [
        ("--model", model.as_path()),
        ("--episodes", demo.as_path()),
        ("--report", page_dir.as_path()),
    ];
    let stdout = ok(run(&eval, &paths), "eval");
    let page = page_dir.join("report.html");
    assert!(stdout.contains(&page.display().to_string()), "{stdout}");
    let html = std::fs::read_to_string(&page).unwrap();
    assert!(html.contains("Average precision") && html.contains("worst first"));
    let md = std::fs::read_to_string(page_dir.join("report.md")).unwrap();
    assert!(
        md.contains("| blue_cube |") && md.contains("| all |"),
        "{md}"
    );
    assert_eq!(
        dreamitate_report::links::broken_links(&page).unwrap(),
        Vec::<(String, String)>::new()
    );
    let view = Command::new(env!("CARGO_BIN_EXE_dreamitate"))
        .arg("view")
        .arg(&page_dir)
        .output()
        .unwrap();
    let view = ok(view, "view");
    assert_eq!(view.trim(), page.display().to_string());
    // Again without --overwrite: refused before any work, the page kept.
    let again = run(&eval, &paths);
    assert!(!again.status.success());
    let err = String::from_utf8_lossy(&again.stderr);
    assert!(err.contains("already holds a report page"), "{err}");
    assert_eq!(std::fs::read_to_string(&page).unwrap(), html);
    let forced: Vec<&str> = eval.iter().copied().chain(["--overwrite"]).collect();
    ok(run(&forced, &paths), "eval --overwrite");
}
