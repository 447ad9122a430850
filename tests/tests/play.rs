//! `scq play` and `scq report` as a user runs them: the pictures are of the engine's own
//! episodes, and the report is one page that loads nothing.

use std::path::Path;

use scq_tests::{json, run, run_ok, scratch, SHORT_PROTOCOL};

/// Trains a short SCQ policy into `dir` (1 run, 10,000 episodes).
fn short_policy(dir: &Path) {
    let mut args = vec!["train", "--method", "scq", "--runs", "1", "--episodes", "10000", "--seed", "5", "--quiet"];
    args.extend(["--out", dir.to_str().unwrap()]);
    args.extend(SHORT_PROTOCOL);
    run_ok(&args);
}

fn frames(svg: &str) -> usize {
    let doc = roxmltree::Document::parse(svg).expect("the SVG is well-formed XML");
    doc.descendants().filter(|n| n.attribute("class") == Some("frame")).count()
}

#[test]
fn play_draws_the_engines_own_episode_as_svg_gif_and_text() {
    let dir = scratch("play");
    let trained = dir.join("scq");
    short_policy(&trained);
    let policy = trained.join("policy-0.bin");
    let (svg, gif, json_out) = (dir.join("ep.svg"), dir.join("ep.gif"), dir.join("ep.json"));
    let start = "2,7,8,1,5,4";
    let mut args = vec!["play", "--policy", policy.to_str().unwrap(), "--start", start, "--seed", "11"];
    for out in [&svg, &gif, &json_out] {
        args.extend(["--out", out.to_str().unwrap()]);
    }
    run_ok(&args);

    let episodes = json(&json_out);
    let ep = &episodes[0];
    let states = ep["frames"].as_array().expect("frames");
    let steps = states.last().unwrap()["step"].as_u64().unwrap() as usize;
    assert!(states.last().unwrap()["captured"].as_bool().unwrap(), "a learned policy captures within the cap");
    assert_eq!(states.len(), steps + 1, "one frame per state: the start and after every step");
    assert_eq!(states[0]["prey"], serde_json::json!([{"x": 2, "y": 7}]), "the prey on the grid, as a list");

    // The same start and seed in `scq eval`: the engine's capture time is the episode's length.
    let starts = dir.join("one.csv");
    std::fs::write(&starts, format!("prey_x,prey_y,pred0_x,pred0_y,pred1_x,pred1_y\n{start}\n")).unwrap();
    let eval = run_ok(&[
        "eval",
        "--policy",
        policy.to_str().unwrap(),
        "--starts",
        starts.to_str().unwrap(),
        "--repeats",
        "1",
        "--seed",
        "11",
    ]);
    let eval: serde_json::Value = serde_json::from_str(&eval).unwrap();
    assert_eq!(eval["mean_capture_time"].as_f64().unwrap(), steps as f64);

    // SVG: one frame group per state, the capture ringed in the last only.
    let text = std::fs::read_to_string(&svg).unwrap();
    assert_eq!(frames(&text), steps + 1);
    let doc = roxmltree::Document::parse(&text).unwrap();
    let groups: Vec<_> = doc.descendants().filter(|n| n.attribute("class") == Some("frame")).collect();
    let captures: Vec<usize> = (0..groups.len())
        .filter(|&k| groups[k].descendants().any(|n| n.attribute("class") == Some("capture")))
        .collect();
    assert_eq!(captures, vec![steps]);
    // Coordination edges appear exactly in the states whose recorded edges are not empty.
    for (k, g) in groups.iter().enumerate() {
        let drawn = g.descendants().filter(|n| n.attribute("class") == Some("edge")).count();
        assert_eq!(drawn, states[k]["edges"].as_array().unwrap().len(), "state {k}");
    }

    // GIF: decodes, the same number of frames.
    let file = std::fs::File::open(&gif).unwrap();
    let mut dec = gif::DecodeOptions::new().read_info(file).expect("the GIF decodes");
    let mut n = 0;
    while dec.read_next_frame().expect("a frame").is_some() {
        n += 1;
    }
    assert_eq!(n, steps + 1);

    // Not on a terminal: one text frame per state on stdout.
    let text = run_ok(&["play", "--policy", policy.to_str().unwrap(), "--start", start, "--seed", "11"]);
    assert_eq!(text.matches('┌').count(), steps + 1);
    assert!(text.contains("CAPTURED"));
}

#[test]
fn play_works_for_more_predators_bigger_grids_and_every_kind_of_policy() {
    let dir = scratch("play-many");
    // The manual policy with 4 predators on 14×14; no rules, so no edges.
    let svg = dir.join("manual.svg");
    let world = ["--set", "world.width=14", "--set", "world.height=14"];
    let mut args =
        vec!["play", "--method", "manual", "--predators", "4", "--seed", "2", "--out", svg.to_str().unwrap()];
    args.extend(world);
    run_ok(&args);
    let text = std::fs::read_to_string(&svg).unwrap();
    let doc = roxmltree::Document::parse(&text).unwrap();
    let first = doc.descendants().find(|n| n.attribute("class") == Some("frame")).unwrap();
    let grid_lines = doc.descendants().find(|n| n.attribute("class") == Some("grid")).unwrap();
    assert_eq!(grid_lines.children().filter(|n| n.has_tag_name("line")).count(), 2 * 15, "a 14×14 grid");
    assert_eq!(first.descendants().filter(|n| n.attribute("class") == Some("predator")).count(), 4);
    assert_eq!(doc.descendants().filter(|n| n.attribute("class") == Some("edge")).count(), 0);

    // Untrained MDP learners: one joint rule over everyone, so an edge in every state, and
    // (all values equal) they stay and never capture: the episode runs to the cap.
    let out = dir.join("mdp.json");
    run_ok(&["play", "--method", "mdp", "--seed", "3", "--max-steps", "20", "--out", out.to_str().unwrap()]);
    let ep = &json(&out)[0];
    let frames = ep["frames"].as_array().unwrap();
    assert_eq!(frames.len(), 21);
    assert!(frames[..20].iter().all(|f| f["edges"] == serde_json::json!([[0, 1]])));
    assert!(!frames[20]["captured"].as_bool().unwrap());

    // Independent learners have no joint rules: no edges ever.
    let out = dir.join("il.json");
    run_ok(&["play", "--method", "il", "--seed", "3", "--max-steps", "20", "--out", out.to_str().unwrap()]);
    assert!(json(&out)[0]["frames"].as_array().unwrap().iter().all(|f| f["edges"] == serde_json::json!([])));
}

#[test]
fn play_refuses_bad_input_clearly() {
    let cases: [(&[&str], &str); 5] = [
        (&["play", "--method", "manual", "--start", "1,1,1,1,3,3"], "--start"),
        (&["play", "--method", "manual", "--start", "1,1,2"], "--start"),
        (&["play", "--method", "manual", "--fps", "0"], "--fps"),
        (&["play", "--method", "manual", "--out", "/tmp/x.bmp"], ".svg"),
        (&["play", "--policy", "/nonexistent/policy-0.bin"], "/nonexistent/policy-0.bin"),
    ];
    for (args, needle) in cases {
        let out = run(args);
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} should fail");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
}

#[test]
fn report_is_one_page_that_loads_nothing() {
    let dir = scratch("report");
    let trained = dir.join("scq");
    short_policy(&trained);
    run_ok(&["report", trained.to_str().unwrap()]);
    let html = std::fs::read_to_string(trained.join("report.html")).unwrap();
    for external in ["http://", "https://", "src=", "@import", "url(//"] {
        assert!(!html.contains(external), "the report refers to something outside it: {external}");
    }
    assert!(html.starts_with("<!DOCTYPE html>"));
    assert!(html.contains("<table") && html.contains("Capture time of the greedy policy"));
    // The curve (inline SVG with the mean line), the final capture time of the summary, and
    // one animated episode.
    let summary = json(&trained.join("summary.json"));
    let final_time = format!("{:.2}", summary["final_capture_time_mean"].as_f64().unwrap());
    assert!(html.contains(&final_time), "the table has the final capture time {final_time}");
    assert!(html.matches("<svg").count() >= 2);
    assert!(html.contains("class=\"frame\""));

    // A reproduction: Table 1 appears as an HTML table.
    let rep = dir.join("reproduce");
    let mut args = vec!["reproduce", "--methods", "manual,scq", "--runs", "1", "--episodes", "2000", "--quiet"];
    args.extend(["--out", rep.to_str().unwrap()]);
    args.extend(SHORT_PROTOCOL);
    run_ok(&args);
    run_ok(&["report", rep.to_str().unwrap(), "--smooth", "3", "--y-axis", "clip=200"]);
    let html = std::fs::read_to_string(rep.join("report.html")).unwrap();
    assert!(html.contains("<th>Paper capture time</th>") && html.contains("<td class=\"num\">13.14</td>"));
    assert!(html.contains("moving mean of 3"));
    assert_eq!(html.matches("class=\"episodes\"").count(), 1);

    // Not an output folder: a clear refusal.
    let out = run(&["report", dir.join("nothing").to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cannot read"));
}

#[test]
fn plot_redraws_the_figure_with_the_options() {
    let dir = scratch("plot");
    short_policy(&dir);
    run_ok(&["plot", dir.to_str().unwrap(), "--smooth", "5", "--y-axis", "linear"]);
    let svg = std::fs::read_to_string(dir.join("curve.svg")).unwrap();
    roxmltree::Document::parse(&svg).expect("the figure is XML");
    assert!(svg.contains("moving mean of 5"));
    let out = run(&["plot", dir.to_str().unwrap(), "--y-axis", "clip=-3"]);
    assert!(!out.status.success());
}
