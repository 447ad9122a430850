//! `scq` as a user runs it: train, eval, solve, reproduce, and clear errors.

use scq_tests::{json, run, run_ok, scratch};

/// A short seeded SCQ run learns a policy close to the hand-written one on the same starts,
/// and far better than where it started; all outputs are written.
#[test]
fn short_scq_run_learns_and_writes_its_outputs() {
    let dir = scratch("train");
    let scq_dir = dir.join("scq");
    let manual_dir = dir.join("manual");
    let (s, m) = (scq_dir.to_str().unwrap(), manual_dir.to_str().unwrap());
    let common = ["--runs", "1", "--seed", "3", "--quiet", "--set", "schedule.test_repeats=2"];
    let mut args = vec!["train", "--method", "scq", "--episodes", "30000", "--out", s];
    args.extend(common);
    run_ok(&args);
    let mut args = vec!["train", "--method", "manual", "--episodes", "0", "--out", m];
    args.extend(common);
    run_ok(&args);
    let scq = json(&scq_dir.join("summary.json"));
    let manual = json(&manual_dir.join("summary.json"));
    let scq_time = scq["final_capture_time_mean"].as_f64().unwrap();
    let manual_time = manual["final_capture_time_mean"].as_f64().unwrap();
    assert_eq!(scq["q_values"], 32_190);
    assert_eq!(scq["capped_in_final_window"], 0);
    assert!(manual_time < 14.0, "manual policy: {manual_time}");
    assert!(scq_time < 1.25 * manual_time, "SCQ after 30k episodes: {scq_time} vs manual {manual_time}");
    let curve = std::fs::read_to_string(scq_dir.join("curve.csv")).unwrap();
    let mut lines = curve.lines();
    assert_eq!(lines.next(), Some("point,episode,run0,mean"));
    let first: f64 = lines.next().unwrap().split(',').nth(2).unwrap().parse().unwrap();
    assert!(
        first > 3.0 * scq_time,
        "the untrained policy ({first}) should be far worse than the learned one ({scq_time})"
    );
    assert_eq!(curve.lines().count(), 1 + 61);
    assert!(std::fs::read_to_string(scq_dir.join("curve.svg")).unwrap().contains("<svg"));

    // The policy file evaluates to a comparable capture time on a CSV of starts.
    let starts = dir.join("starts.csv");
    std::fs::write(&starts, "prey_x,prey_y,pred0_x,pred0_y,pred1_x,pred1_y\n5,5,0,0,9,9\n2,3,7,7,2,8\n0,0,5,5,1,6\n")
        .unwrap();
    let policy = scq_dir.join("policy-0.bin");
    let out = run_ok(&[
        "eval",
        "--policy",
        policy.to_str().unwrap(),
        "--starts",
        starts.to_str().unwrap(),
        "--repeats",
        "20",
    ]);
    let eval: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(eval["episodes"], 60);
    assert_eq!(eval["capped"], 0);
    let t = eval["mean_capture_time"].as_f64().unwrap();
    assert!(t > 1.0 && t < 30.0, "eval capture time {t}");

    // A truncated policy file is an error that names it, not a crash.
    let bytes = std::fs::read(&policy).unwrap();
    let cut = dir.join("cut.bin");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let out = run(&["eval", "--policy", cut.to_str().unwrap(), "--starts", starts.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("cut.bin"), "{}", String::from_utf8_lossy(&out.stderr));
}

/// The same seed gives the same bits; another seed does not.
#[test]
fn training_is_deterministic_for_a_seed() {
    let dir = scratch("determinism");
    let train = |name: &str, seed: &str| {
        let d = dir.join(name);
        run_ok(&[
            "train",
            "--method",
            "scq",
            "--runs",
            "2",
            "--episodes",
            "1500",
            "--seed",
            seed,
            "--quiet",
            "--out",
            d.to_str().unwrap(),
        ]);
        (std::fs::read(d.join("curve.csv")).unwrap(), std::fs::read(d.join("policy-1.bin")).unwrap())
    };
    let a = train("a", "5");
    let b = train("b", "5");
    let c = train("c", "6");
    assert_eq!(a, b);
    assert_ne!(a.1, c.1);
}

#[test]
fn partners_by_place_learn_the_papers_values_with_two_predators_and_differ_with_three() {
    // With two predators the one partner is the one pair: the same rules, the same curve. With
    // three, agent 0's pair values serve both partners, so what it learns changes.
    let dir = scratch("partners");
    let train = |name: &str, predators: &str, partners: &str| {
        let d = dir.join(name);
        let mut args = vec!["train", "--method", "scq", "--runs", "1", "--episodes", "1000", "--seed", "3", "--quiet"];
        args.extend(["--predators", predators, "--out", d.to_str().unwrap()]);
        args.extend(["--set", partners]);
        args.extend(scq_tests::SHORT_PROTOCOL);
        run_ok(&args);
        (std::fs::read(d.join("curve.csv")).unwrap(), json(&d.join("summary.json")))
    };
    let (id2, s_id2) = train("id-2", "2", "rules.partners=\"id\"");
    let (place2, s_place2) = train("place-2", "2", "rules.partners=\"place\"");
    assert_eq!(id2, place2);
    assert_eq!(s_id2["q_values"], s_place2["q_values"]);
    let (id3, s_id3) = train("id-3", "3", "rules.partners=\"id\"");
    let (place3, s_place3) = train("place-3", "3", "rules.partners=\"place\"");
    assert_ne!(id3, place3);
    assert_eq!(s_id3["q_values"], 95_085);
    assert_eq!(s_place3["q_values"], 63_885);
    assert_eq!(s_place3["config"]["rules"]["partners"], "place");
}

#[test]
fn the_scaling_study_measures_every_row_in_one_process_and_as_processes() {
    let dir = scratch("bench-scale");
    let md = dir.join("scale.md");
    let flags = ["bench", "--scale", "--predators", "2,3", "--size", "8", "--episodes", "5", "--launched"];
    let mut args = flags.to_vec();
    args.extend(["--partners", "place", "--out", md.to_str().unwrap()]);
    run_ok(&args);
    let text = std::fs::read_to_string(&md).unwrap();
    let rows: Vec<Vec<&str>> = text
        .lines()
        .filter(|l| l.starts_with("| 2 ") || l.starts_with("| 3 "))
        .map(|l| l.split('|').map(str::trim).filter(|c| !c.is_empty()).collect())
        .collect();
    assert_eq!(rows.len(), 4, "{text}");
    // The ring is measured once for each count of predators, for both maximisers.
    assert_eq!(rows[0][13], rows[1][13], "{text}");
    assert_eq!(rows[2][13], rows[3][13], "{text}");
    // How the launched step a process and the ring's hop grew from the first count to the
    // last, for each maximiser, from the table's own figures.
    let growth = text.lines().find(|l| l.starts_with("Launched, beside the floor")).unwrap_or_else(|| panic!("{text}"));
    for maximizer in ["ve", "max-plus"] {
        let hops = format!("the ring's hop {} → {} µs", rows[0][13], rows[2][13]);
        assert!(growth.contains(&format!("{maximizer}: µs a step launched a process ")), "{growth}");
        assert!(growth.contains("from 4 to 5 processes") && growth.contains(&hops), "{growth}");
    }
    for r in &rows {
        assert_eq!(r.len(), 15, "{r:?}");
        // The floor beside the launches: a hop around a ring of as many processes, and the
        // launched step against its messages hopping at that floor (µs a step rounded to 1).
        let (step, messages): (f64, f64) = (r[10].parse().unwrap(), r[11].parse().unwrap());
        let (hop, ratio): (f64, f64) = (r[13].parse().unwrap(), r[14].parse().unwrap());
        assert!(hop > 0.0 && hop < 10_000.0, "{r:?}");
        let expected = step / (messages * hop);
        assert!((ratio - expected).abs() <= 0.01 + 0.5 / (messages * hop) + 0.02 * expected, "{r:?}");
        for c in [5, 6, 7, 8, 9, 10, 11] {
            let v: f64 = r[c].parse().unwrap_or_else(|_| panic!("column {c} of {r:?}"));
            assert!(v > 0.0, "{r:?}");
        }
        // The processes' context switches a step, from their logs (none is possible where
        // every wait found its message while yielding).
        let switches: f64 = r[12].parse().unwrap_or_else(|_| panic!("context switches of {r:?}"));
        assert!(switches.is_finite() && switches >= 0.0, "{r:?}");
        // The processes' own count of what they sent: max-plus sends what it sends in one
        // process (up to the test phases, whose iterations depend on the values learned). VE
        // follows the env-server's step plans in both; between processes it also sends
        // strategies to the env-server (a few more messages), or they ride with the payoffs to
        // the agent that fixes the action, which then sends the env both actions (one message
        // fewer for each: at 2 predators, agent 0's strategy rides to agent 1 in every step).
        // VE: the largest table a lane its plan allows, and the largest one its steps built.
        if r[3] == "ve" {
            let (planned, built) = r[4].split_once(" / ").unwrap_or_else(|| panic!("planned / built in {r:?}"));
            let (planned, built): (u64, u64) = (planned.parse().unwrap(), built.parse().unwrap());
            assert!((5..=planned).contains(&built), "{r:?}");
        }
        let (inside, launched): (f64, f64) = (r[6].parse().unwrap(), r[11].parse().unwrap());
        match (r[0], r[3]) {
            (_, "max-plus") => assert!((launched - inside).abs() <= 0.02 * inside, "{r:?}"),
            ("2", _) => assert!((launched - (inside - 1.0)).abs() <= 0.02 * inside, "{r:?}"),
            _ => assert!(launched <= 1.1 * inside && launched >= inside - r[0].parse::<f64>().unwrap() + 1.0, "{r:?}"),
        }
    }
    // What the messages are, by kind: each agent gets one observation and sends one actions
    // message a step (and one more of each at an episode's end, where the last step only
    // learns); the kinds add up to the row's messages a step (those under 0.05 are left out).
    for r in &rows {
        let head = format!("- {}, {}: ", r[0], r[3]);
        let line = text.lines().find(|l| l.starts_with(&head)).unwrap_or_else(|| panic!("{head}in {text}"));
        // Max-plus rows end with the iterations its decisions took, as counted for each step.
        let (body, iterations) = match line[head.len()..].split_once("; ") {
            Some((body, it)) => (body, Some(it)),
            None => (&line[head.len()..], None),
        };
        match (r[3], iterations) {
            ("max-plus", Some(it)) => {
                let words: Vec<&str> = it.split(' ').collect();
                let (mean, of): (f64, f64) = (words[0].parse().unwrap(), words[5].parse().unwrap());
                assert!(words[1..5] == ["iterations", "a", "decision", "of"] && (1.0..=of).contains(&mean), "{line}");
            }
            ("ve", None) => {}
            _ => panic!("iterations only for max-plus rows: {line}"),
        }
        let kinds: Vec<(&str, f64)> = body
            .split(", ")
            .map(|k| {
                let (name, v) = k.rsplit_once(' ').unwrap_or_else(|| panic!("{k} in {line}"));
                (name, v.parse().unwrap_or_else(|_| panic!("{k} in {line}")))
            })
            .collect();
        let of = |name: &str| kinds.iter().find(|k| k.0 == name).map_or(0.0, |k| k.1);
        let n: f64 = r[0].parse().unwrap_or_else(|_| panic!("predators in {r:?}"));
        let per_agent = (n - 0.05)..=(n * 1.1);
        assert!(per_agent.contains(&of("observations")) && per_agent.contains(&of("actions")), "{line}");
        let (sum, total): (f64, f64) = (kinds.iter().map(|k| k.1).sum(), r[6].parse().unwrap());
        assert!(sum <= total + 0.05 * kinds.len() as f64 && sum >= total - 0.5, "{line} against {total}");
    }
    // Max-plus against exact VE on the study's own graphs: two predators make no cycle; every
    // count is within the states drawn.
    for n in ["2", "3"] {
        let head = format!("- {n}: ");
        let line = text
            .lines()
            .find(|l| l.starts_with(&head) && l.contains("states with a cycle"))
            .unwrap_or_else(|| panic!("no max-plus gap line for {n} in {text}"));
        let numbers: Vec<usize> = line[head.len()..]
            .split(|c: char| !c.is_ascii_digit())
            .filter(|w| !w.is_empty())
            .take(4)
            .map(|w| w.parse().unwrap())
            .collect();
        let (cyclic, states, optimal) = (numbers[0], numbers[1], numbers[2]);
        assert!(optimal <= cyclic && cyclic <= states && states == 200, "{line}");
        if n == "2" {
            assert_eq!(cyclic, 0, "{line}");
        }
    }
    // Partners by place: the third predator adds one agent's rules, not a pair's.
    let total = |r: &Vec<&str>| r[2].parse::<usize>().unwrap();
    let (two, three) = (total(&rows[0]), total(&rows[2]));
    let individual = 63 * 5;
    assert_eq!(three - two, two - 2 * individual + individual, "{text}");
}

#[test]
fn solve_prints_the_optimal_joint_action() {
    let dir = scratch("solve");
    let f = dir.join("problem.json");
    std::fs::write(
        &f,
        r#"{"agents":[{"actions":2},{"actions":3},{"actions":2}],
            "rules":[{"actions":[[0,1],[1,2]],"value":4},{"actions":[[1,2],[2,0]],"value":-1},
                     {"actions":[[2,1]],"value":0.5},{"actions":[[0,0]],"value":3.5}]}"#,
    )
    .unwrap();
    let out: serde_json::Value = serde_json::from_str(&run_ok(&["solve", f.to_str().unwrap()])).unwrap();
    assert_eq!(out["actions"], serde_json::json!([1, 2, 1]));
    assert_eq!(out["payoff"], 4.5);
    std::fs::write(&f, r#"{"agents":[{"actions":2}],"rules":[{"actions":[[3,0]],"value":1}]}"#).unwrap();
    let bad = run(&["solve", f.to_str().unwrap()]);
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("agent 3"));
}

#[test]
fn solve_picks_an_elimination_order_that_fits_when_the_problem_names_none() {
    // A star of 16 agents: eliminating the hub first needs a table over the 15 leaves
    // (5^15 entries, refused); the min-degree order takes the leaves first.
    let dir = scratch("solve-star");
    let f = dir.join("star.json");
    let mut rules: Vec<serde_json::Value> =
        (1..16).map(|leaf| serde_json::json!({"actions": [[0, 1], [leaf, 2]], "value": 1})).collect();
    rules.push(serde_json::json!({"actions": [[0, 3]], "value": 2}));
    let agents = vec![serde_json::json!({"actions": 5}); 16];
    let problem = |order: Option<Vec<usize>>| {
        let mut p = serde_json::json!({"agents": agents, "rules": rules});
        if let Some(o) = order {
            p["order"] = serde_json::json!(o);
        }
        p.to_string()
    };
    std::fs::write(&f, problem(None)).unwrap();
    let out: serde_json::Value = serde_json::from_str(&run_ok(&["solve", f.to_str().unwrap()])).unwrap();
    let mut best = vec![2; 16];
    best[0] = 1;
    assert_eq!(out["actions"], serde_json::json!(best));
    assert_eq!(out["payoff"], 15.0);
    // An order the problem names is kept, and this one does not fit.
    std::fs::write(&f, problem(Some((0..16).collect()))).unwrap();
    let refused = run(&["solve", f.to_str().unwrap()]);
    assert!(!refused.status.success());
    assert!(String::from_utf8_lossy(&refused.stderr).contains("needs a table of"));
}

#[test]
fn config_errors_name_the_key() {
    let dir = scratch("config");
    let out = run(&["train", "--set", "world.widht=12", "--out", dir.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("widht"), "{}", String::from_utf8_lossy(&out.stderr));
    let file = dir.join("bad.toml");
    std::fs::write(&file, "method = \"scq\"\n[learning]\nepsilon = 2.0\n").unwrap();
    let out = run(&["train", "--config", file.to_str().unwrap(), "--out", dir.to_str().unwrap()]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("learning.epsilon") && err.contains("bad.toml"), "{err}");
    let out = run(&["train", "--method", "sarsa", "--out", dir.to_str().unwrap()]);
    assert!(String::from_utf8_lossy(&out.stderr).contains("method"));
}

#[test]
fn reproduce_writes_the_table_and_the_figure() {
    let dir = scratch("reproduce");
    run_ok(&[
        "reproduce",
        "--runs",
        "2",
        "--episodes",
        "500",
        "--quiet",
        "--methods",
        "il,manual,scq,mdp,hybrid,dvf",
        "--set",
        "starts.count=10",
        "--out",
        dir.to_str().unwrap(),
    ]);
    let table = std::fs::read_to_string(dir.join("table.md")).unwrap();
    for row in [
        "Independent learners",
        "Manual policy",
        "Sparse cooperative",
        "MDP learners",
        "Hybrid",
        "Distributed value function",
        "32,190",
        "242,550",
        "97,020",
    ] {
        assert!(table.contains(row), "table.md lacks {row}:\n{table}");
    }
    assert!(std::fs::read_to_string(dir.join("curves.svg")).unwrap().contains("<svg"));
}

/// `scq reproduce --ablations` on a small budget: one row per reading (and the paper's and the
/// default's), one column per method, the figure with one panel per row; a second run reuses
/// every cell and writes the same table.
#[test]
fn ablations_write_one_row_per_reading_and_reuse_finished_cells() {
    let dir = scratch("ablations");
    let out = dir.join("grid");
    let args = [
        "reproduce",
        "--ablations",
        "--runs",
        "1",
        "--episodes",
        "200",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
        "--set",
        "starts.count=4",
        "--set",
        "schedule.test_interval=100",
        "--set",
        "schedule.test_repeats=1",
        "--set",
        "schedule.test_max_steps=100",
        "--set",
        "schedule.final_window=2",
    ];
    let first = run_ok(&args);
    assert!(!first.contains("reusing"));
    let table = std::fs::read_to_string(out.join("ablations.md")).unwrap();
    let rows: Vec<&str> = table.lines().filter(|l| l.starts_with('|')).collect();
    // Header, separator, the paper, the default and seven readings.
    assert_eq!(rows.len(), 2 + 1 + 1 + 7, "{table}");
    let columns = |l: &str| l.trim_matches('|').split('|').count();
    assert!(rows.iter().all(|r| columns(r) == 1 + 5 + 1), "{table}");
    assert!(rows[0].contains("Independent learners") && rows[0].contains("Hybrid") && rows[0].contains("distance"));
    assert!(rows[2].contains("16.86") && rows[2].contains("13.14"));
    for reading in [
        "capture_support",
        "exploration",
        "ties",
        "individual_rules",
        "penalty_replacement",
        "penalty_ends_episode",
        "move_order",
    ] {
        assert_eq!(rows.iter().filter(|r| r.contains(&format!("`{reading}`"))).count(), 1, "{reading}");
    }
    // Only SCQ reads rules.individual_rules: the other cells of that row are the default's.
    let individual = rows.iter().find(|r| r.contains("`individual_rules`")).unwrap();
    assert_eq!(individual.matches("= default").count(), 4, "{individual}");
    let svg = std::fs::read_to_string(out.join("ablations.svg")).unwrap();
    assert!(svg.contains("<svg") && svg.contains("penalty_ends_episode") && svg.contains("move_order"));

    let second = run_ok(&args);
    // Cells trained: 5 for the default and each world reading (4 of them), 4 (not manual) for
    // exploration and ties, 1 (SCQ) for individual rules.
    let cells = 5 + 4 * 5 + 2 * 4 + 1;
    assert_eq!(second.matches("reusing").count(), cells, "{second}");
    let again = std::fs::read_to_string(out.join("ablations.md")).unwrap();
    let body = |t: &str| t.lines().filter(|l| l.starts_with('|')).map(str::to_string).collect::<Vec<_>>();
    assert_eq!(body(&again), body(&table));

    // The report of a grid shows its table and figure before the default row's methods.
    run_ok(&["report", out.to_str().unwrap(), "--no-episodes"]);
    let html = std::fs::read_to_string(out.join("report.html")).unwrap();
    assert!(html.contains("The paper&#39;s readings") || html.contains("The paper's readings"));
    assert!(html.contains("`move_order`") || html.contains("move_order"));
    assert!(!html.contains("http://") && !html.contains("https://"));
}

#[test]
fn bench_says_how_its_binary_was_built() {
    // Figures of a plain and of a profile-guided build are not comparable: the first line
    // says which build printed them (`scripts/build-pgo` names its own).
    let out = run_ok(&["bench", "--methods", "manual", "--runs", "1", "--repeats", "1", "--episodes", "2"]);
    let first = out.lines().next().unwrap_or_default();
    if std::env::var_os("SCQ_BINARIES").is_some() {
        assert!(first.starts_with("build: "), "{out}");
    } else {
        assert_eq!(first, "build: release", "{out}");
    }
    assert!(out.contains("manual"), "{out}");
}

#[test]
fn bench_ring_measures_a_hop_for_each_count_of_processes() {
    // The floor under a launch's hops: a token around rings of 2 and 3 processes through the
    // transport. Each count gets its row, with a hop that took some time and, beyond one
    // process a core, context switches of its members.
    let out = run_ok(&["bench", "--ring", "2,3", "--ring-hops", "3000"]);
    let rows: Vec<Vec<f64>> = out
        .lines()
        .filter_map(|l| l.split_whitespace().map(|w| w.parse::<f64>().ok()).collect::<Option<Vec<f64>>>())
        .filter(|r| r.len() == 4)
        .collect();
    assert_eq!(rows.iter().map(|r| r[0]).collect::<Vec<_>>(), [2.0, 3.0], "{out}");
    for r in &rows {
        assert!(r[1] > 0.0 && r[1] < 10_000.0, "µs per hop out of range: {out}");
        assert!((r[3] - r[1] * r[0]).abs() < 0.1 + 0.01 * r[3], "the last column is µs per hop × processes: {out}");
    }
    // A ring needs another process, and has at most one per endpoint of a run.
    for bad in ["1", "19"] {
        let o = run(&["bench", "--ring", bad]);
        assert!(!o.status.success());
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains("a ring has 2 to 18 processes"), "{err}");
    }
}
