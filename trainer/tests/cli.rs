//! The `trainer` binary: bad input exits 2 with a message naming the problem;
//! a tiny train -> eval round trip prints the table and the JSON keys.

use std::process::Command;

fn trainer() -> Command {
    Command::new(env!("CARGO_BIN_EXE_trainer"))
}

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("informarl-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn run_err(args: &[&str]) -> (i32, String) {
    let o = trainer().args(args).output().unwrap();
    (o.status.code().unwrap_or(-1), String::from_utf8_lossy(&o.stderr).to_string())
}

/// The help's figures for the transfer preset's refinement are the preset's own
/// (they are prose, so they go stale when the preset changes without this check).
#[test]
fn the_help_names_the_transfer_refinement_as_the_preset_has_it() {
    let r = trainer::stages::TRANSFER_REFINE;
    let o = trainer().args(["train", "--help"]).output().unwrap();
    let help = String::from_utf8_lossy(&o.stdout).split_whitespace().collect::<Vec<_>>().join(" ");
    assert!(o.status.success());
    let default = format!("Default: the transfer preset's {};", r.env_steps);
    assert!(help.contains(&default), "--refine-env-steps help lacks {default:?}");
    let millions = format!("a refinement stage of {}M env-steps with {} agents", r.env_steps as f64 / 1e6, r.agents);
    assert!(help.contains(&millions), "--preset help lacks {millions:?}");
}

#[test]
fn bad_input_exits_2_naming_the_problem() {
    let out = tmp("bad");
    let o = out.to_str().unwrap();
    let (c, e) = run_err(&["train", "--task", "maze", "--out", o]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("maze"), "{e}");
    let (c, e) = run_err(&["train", "--agents", "0", "--out", o]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("agents"), "{e}");
    let (c, e) = run_err(&["train", "--num-mini-batch", "7", "--out", o]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("num_mini_batch"), "{e}");
    let (c, e) = run_err(&["train", "--obstacles", "5..2", "--out", o]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("obstacles"), "{e}");
    let (c, e) = run_err(&["train", "--model", "maddpg", "--lr-decay", "--out", o]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("--lr-decay"), "{e}");
    assert!(!e.contains("panicked"), "{e}");
    let (c, e) = run_err(&["train", "--model", "qmix", "--penalties-own", "--out", o]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("--penalties-own"), "{e}");
    let (c, e) = run_err(&["train", "--task", "line", "--penalties-own", "--out", o]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("penalties_own") && e.contains("line"), "{e}");
    let (c, e) = run_err(&["train", "--model", "rmappo", "--obs-mode", "nbd", "--nbd-dist", "0", "--out", o]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("nbd_dist"), "{e}");
    let (c, e) = run_err(&["train", "--model", "rmappo", "--max-nbd-entities", "8", "--out", o]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("--obs-mode nbd"), "{e}");
    let (c, e) = run_err(&["train", "--obs-mode", "nbd", "--nbd-dist", "0.5", "--out", o]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("--nbd-dist"), "{e}");
    let (c, e) = run_err(&["train", "--model", "rmappo", "--gnn-layers", "3", "--out", o]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("--gnn-layers"), "{e}");
    let (c, e) =
        run_err(&["train", "--gnn-hidden", "0", "--preset", "fast", "--env-steps", "400", "--worlds", "8", "--out", o]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("gnn_hidden"), "{e}");
    let (c, e) = run_err(&["train", "--entropy-coef=-0.01", "--out", o]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("entropy_coef"), "{e}");
    let (c, e) = run_err(&["train", "--agent-margin-waiver", "0.7", "--out", o]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("agent_margin_waiver"), "{e}");
    let (c, e) = run_err(&["experiment", "transfer", "--dry-run", "--shield-settings", "goal_zone=0.2"]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("--shield"), "{e}");
    let (c, e) = run_err(&["experiment", "transfer", "--dry-run", "--shield", "--shield-settings", "goal_zone=x"]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("goal_zone"), "{e}");

    std::fs::create_dir_all(&out).unwrap();
    let bogus = out.join("bogus.safetensors");
    std::fs::write(&bogus, b"definitely not a checkpoint").unwrap();
    let (c, e) = run_err(&["eval", "--checkpoint", bogus.to_str().unwrap()]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("bogus.safetensors"), "{e}");
    let (c, e) = run_err(&["eval", "--checkpoint", out.join("missing").to_str().unwrap()]);
    assert_eq!(c, 2, "{e}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn train_then_eval_round_trip() {
    let out = tmp("roundtrip");
    let o = out.to_str().unwrap();
    let t = trainer()
        .args([
            "train",
            "--agents",
            "2",
            "--obstacles",
            "1",
            "--worlds",
            "8",
            "--env-steps",
            "400",
            "--num-mini-batch",
            "2",
            "--ppo-epochs",
            "2",
            "--eval-episodes",
            "4",
            "--checkpoint-every",
            "1",
            "--quiet",
            "--out",
            o,
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&t.stdout);
    assert!(t.status.success(), "{}", String::from_utf8_lossy(&t.stderr));
    assert!(stdout.contains("reward") && stdout.contains("S%"), "{stdout}");
    // Re-using the folder without --resume would overwrite saved work: refused.
    let again = trainer().args(["train", "--agents", "2", "--out", o]).output().unwrap();
    assert_eq!(again.status.code(), Some(2));

    let e = trainer()
        .args(["eval", "--checkpoint", o, "--agents", "5", "--obstacles", "0..4", "--episodes", "6", "--json"])
        .output()
        .unwrap();
    assert!(e.status.success(), "{}", String::from_utf8_lossy(&e.stderr));
    let v: serde_json::Value = serde_json::from_slice(&e.stdout).expect("one JSON object");
    for k in ["reward", "T", "col", "S"] {
        assert!(v.get(k).and_then(|x| x.as_f64()).is_some(), "key {k} missing in {v}");
    }
    let s = v["S"].as_f64().unwrap();
    assert!((0.0..=100.0).contains(&s));
    let t_ = v["T"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&t_));
    // Through the contact shield: said in the JSON and above the table.
    let sh = trainer()
        .args(["eval", "--checkpoint", o, "--agents", "5", "--episodes", "6", "--json", "--shield"])
        .output()
        .unwrap();
    assert!(sh.status.success(), "{}", String::from_utf8_lossy(&sh.stderr));
    let v: serde_json::Value = serde_json::from_slice(&sh.stdout).expect("one JSON object");
    assert_eq!(v["shield"].as_bool(), Some(true), "{v}");
    let sh = trainer().args(["eval", "--checkpoint", o, "--episodes", "2", "--shield"]).output().unwrap();
    let text = String::from_utf8_lossy(&sh.stdout);
    assert!(text.contains("contact shield") && text.contains("reward"), "{text}");

    // The GNN's depth and width from the command line: recorded, and the checkpoint
    // evaluates with them (a 3-layer, 8-wide network has other tensor shapes).
    let deep = tmp("deep");
    let t = trainer()
        .args(["train", "--agents", "2", "--obstacles", "1", "--worlds", "8", "--env-steps", "400"])
        .args(["--num-mini-batch", "2", "--ppo-epochs", "1", "--eval-every", "0", "--quiet"])
        .args(["--gnn-layers", "3", "--gnn-hidden", "8", "--entropy-coef", "0.003", "--spawn-scale", "0.8"])
        .args(["--out", deep.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(t.status.success(), "{}", String::from_utf8_lossy(&t.stderr));
    let spec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(deep.join("spec.json")).unwrap()).unwrap();
    assert_eq!(
        (spec["model"]["gnn_layers"].as_u64(), spec["model"]["gnn_hidden"].as_u64()),
        (Some(3), Some(8)),
        "{spec}"
    );
    assert_eq!(spec["train"]["entropy_coef"].as_f64().map(|v| (v * 1e6).round()), Some(3000.0), "{spec}");
    let run_eval = |extra: &[&str]| {
        let e = trainer()
            .args(["eval", "--checkpoint", deep.to_str().unwrap(), "--episodes", "2"])
            .args(extra)
            .output()
            .unwrap();
        assert!(e.status.success(), "{}", String::from_utf8_lossy(&e.stderr));
        String::from_utf8_lossy(&e.stdout).to_string()
    };
    run_eval(&["--json"]);
    // Trained in boxes scaled by 0.8: the table says it evaluated in them, unless told the paper's.
    let own = run_eval(&[]);
    assert!(own.contains("spawn boxes scaled by 0.8") && own.contains("reward"), "{own}");
    let paper = run_eval(&["--spawn-scale", "1"]);
    assert!(!paper.contains("spawn boxes") && paper.contains("reward"), "{paper}");
    let _ = std::fs::remove_dir_all(&deep);
    // The neighbourhood observation's slots from the command line: 6 + 2 * 8 wide.
    let nbd = tmp("nbd");
    let t = trainer()
        .args(["train", "--model", "rmappo", "--obs-mode", "nbd", "--nbd-dist", "0.5", "--max-nbd-entities", "8"])
        .args(["--agents", "2", "--obstacles", "1", "--worlds", "8", "--env-steps", "400", "--num-mini-batch", "2"])
        .args(["--ppo-epochs", "1", "--eval-every", "0", "--quiet", "--out", nbd.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(t.status.success(), "{}", String::from_utf8_lossy(&t.stderr));
    let spec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(nbd.join("spec.json")).unwrap()).unwrap();
    assert_eq!(spec["model"]["kind"]["Mlp"]["obs_dim"].as_u64(), Some(22), "{spec}");
    assert_eq!((spec["env"]["nbd_dist"].as_f64(), spec["env"]["max_nbd_entities"].as_u64()), (Some(0.5), Some(8)));
    let _ = std::fs::remove_dir_all(&nbd);

    let png = out.join("curves.png");
    let p = trainer().args(["plot", o, "--out", png.to_str().unwrap()]).output().unwrap();
    assert!(p.status.success(), "{}", String::from_utf8_lossy(&p.stderr));
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn an_experiment_trains_evaluates_tabulates_and_resumes_without_retraining() {
    let out = tmp("experiment");
    let o = out.to_str().unwrap();
    let args = ["experiment", "critic", "--seeds", "2", "--env-steps", "3200", "--episodes", "4", "--out", o];
    let first = trainer().args(args).output().unwrap();
    let err = String::from_utf8_lossy(&first.stderr);
    assert!(first.status.success(), "{err}");
    assert!(err.contains("estimated training time"), "{err}");
    let md = std::fs::read_to_string(out.join("RESULTS.md")).unwrap();
    assert!(md.contains("| graph critic") && md.contains("| concatenated observations"), "{md}");
    assert!(md.contains("4 jobs (2 seeds each)"), "{md}");
    for g in ["informarl-target-n3", "informarl-concat-critic-target-n3"] {
        assert!(out.join("plots").join(format!("{g}.png")).exists(), "{g}: no plot");
    }
    // As after a kill between the end of a job's training and its bookkeeping: the
    // job resumes from its checkpoint (nothing left to train) and the table is remade.
    let job = out.join("runs").join("informarl-target-n3-s2");
    std::fs::remove_file(job.join("done.json")).unwrap();
    let before = std::fs::read_to_string(job.join("metrics.jsonl")).unwrap();
    let second = trainer().args(args).output().unwrap();
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(second.status.success(), "{err}");
    assert!(err.contains("3 done, 1 to train") && err.contains("resuming informarl-target-n3-s2"), "{err}");
    assert_eq!(std::fs::read_to_string(job.join("metrics.jsonl")).unwrap(), before, "no iteration was trained again");
    assert_eq!(std::fs::read_to_string(out.join("RESULTS.md")).unwrap(), md);
    let third = trainer().args(args).output().unwrap();
    assert!(String::from_utf8_lossy(&third.stderr).contains("4 done, 0 to train"));
    // The same jobs evaluated through the contact shield: nothing trained, the cells
    // evaluated again and cached apart, the table says so; the unshielded cells stay.
    let cells = |suffix: &str| {
        std::fs::read_dir(out.join("cells"))
            .unwrap()
            .filter(|e| e.as_ref().unwrap().path().to_str().unwrap().ends_with(suffix))
            .count()
    };
    let plain = cells(".json");
    let shielded = trainer().args(args).arg("--shield").output().unwrap();
    let err = String::from_utf8_lossy(&shielded.stderr);
    assert!(shielded.status.success() && err.contains("4 done, 0 to train"), "{err}");
    let md_shield = std::fs::read_to_string(out.join("RESULTS.md")).unwrap();
    assert!(md_shield.contains("through the contact shield"), "{md_shield}");
    assert_eq!(cells("--shield.json"), plain, "one shielded cell per unshielded one");
    std::fs::write(out.join("RESULTS.md"), &md).unwrap();
    // A bigger budget trains the same jobs further; a smaller one is refused.
    let mut more = args;
    more[5] = "6400";
    let fourth = trainer().args(more).output().unwrap();
    let err = String::from_utf8_lossy(&fourth.stderr);
    assert!(fourth.status.success(), "{err}");
    assert!(err.contains("0 done, 4 to train") && err.contains("resuming informarl-target-n3-s1"), "{err}");
    let done_steps = || -> serde_json::Value {
        let done: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(job.join("done.json")).unwrap()).unwrap();
        done["env_steps"].clone()
    };
    assert_eq!(done_steps(), 6400);
    // A budget that is not a whole number of iterations (3,200 env-steps each) trains
    // what fits, and then counts as done: 8,000 trains no more than 6,400.
    more[5] = "8000";
    let fifth = trainer().args(more).output().unwrap();
    let err = String::from_utf8_lossy(&fifth.stderr);
    assert!(fifth.status.success() && err.contains("0 done, 4 to train"), "{err}");
    assert_eq!(done_steps(), 6400);
    let sixth = trainer().args(more).output().unwrap();
    let err = String::from_utf8_lossy(&sixth.stderr);
    assert!(err.contains("4 done, 0 to train"), "{err}");
    let mut less = args;
    less[5] = "1600";
    let (c, e) = run_err(&less);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("more than this experiment's 1600"), "{e}");
    let _ = std::fs::remove_dir_all(&out);
}

#[test]
fn compare_runs_chosen_off_policy_rows_and_names_an_unknown_method() {
    let out = tmp("compare-offpolicy");
    let o = out.to_str().unwrap();
    let (c, e) = run_err(&["experiment", "compare", "--methods", "qmix-global,dqn-global", "--out", o]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("dqn-global") && e.contains("vdn-global") && !e.contains("panicked"), "{e}");
    let (c, e) = run_err(&["experiment", "tasks", "--methods", "qmix-global", "--out", o]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("compare"), "{e}");
    let args = [
        "experiment",
        "compare",
        "--methods",
        "vdn-global,rvdn-global",
        "--agents",
        "2",
        "--seeds",
        "1",
        "--env-steps",
        "3200",
        "--episodes",
        "3",
        "--out",
        o,
    ];
    let r = trainer().args(args).output().unwrap();
    let err = String::from_utf8_lossy(&r.stderr);
    assert!(r.status.success(), "{err}");
    let md = std::fs::read_to_string(out.join("RESULTS.md")).unwrap();
    assert!(md.contains("| VDN global, N=2 |") && md.contains("| RVDN global, N=2 |"), "{md}");
    // Each row was evaluated from its own off-policy checkpoint.
    for g in ["vdn-global-target-n2-s1", "rvdn-global-target-n2-s1"] {
        let ck = out.join("runs").join(g).join("checkpoints");
        let n =
            std::fs::read_dir(&ck).unwrap().filter(|e| e.as_ref().unwrap().path().extension().unwrap() == "offpolicy");
        assert!(n.count() > 0, "{g}: no .offpolicy checkpoint");
    }
    assert_eq!(std::fs::read_dir(out.join("cells")).unwrap().count(), 2);
    let _ = std::fs::remove_dir_all(&out);
}

/// The newest checkpoint file of a run folder: its name, its safetensors header (a
/// JSON object, whose key order varies between writes) and a digest of its tensor bytes.
fn last_checkpoint(run: &std::path::Path) -> (String, serde_json::Value, u64) {
    use std::hash::{Hash, Hasher};
    let mut files: Vec<_> = std::fs::read_dir(run.join("checkpoints")).unwrap().map(|e| e.unwrap().path()).collect();
    files.sort();
    let p = files.pop().expect("a checkpoint");
    let bytes = std::fs::read(&p).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + n]).unwrap();
    let mut h = std::collections::hash_map::DefaultHasher::new();
    bytes[8 + n..].hash(&mut h);
    (p.file_name().unwrap().to_string_lossy().into_owned(), header, h.finish())
}

#[test]
fn a_staged_run_equals_its_two_commands_and_resumes_across_the_stage_boundary() {
    // The transfer preset with a small budget: 2 iterations of 3 agents, then a
    // refinement of 2 iterations with 4 agents and shield distillation (the flag's
    // weight goes to the refinement alone).
    let small = ["--preset", "transfer", "--worlds", "8", "--env-steps", "400", "--eval-every", "0"];
    let quiet = ["--eval-episodes", "2", "--checkpoint-every", "1", "--quiet"];
    let staged = tmp("staged");
    let t = trainer()
        .args(["train"])
        .args(small)
        .args(quiet)
        .args(["--refine-env-steps", "400", "--refine-agents", "4", "--out", staged.to_str().unwrap()])
        .args(["--distill-shield", "1"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&t.stderr);
    assert!(t.status.success(), "{err}");
    assert!(err.contains("then a refinement with 4 agents for 400 env-steps"), "{err}");
    assert!(err.contains("stage 1: 2 iterations, 400 env-steps"), "{err}");
    let spec: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(staged.join("spec.json")).unwrap()).unwrap();
    assert_eq!(spec["env"]["agents"].as_u64(), Some(4), "{spec}");
    assert_eq!(spec["env"]["margin_waived_at_goal"].as_bool(), Some(true), "{spec}");
    assert_eq!(spec["train"]["lr_decay"].as_bool(), Some(true), "{spec}");
    assert_eq!(spec["train"]["distill_shield"].as_f64(), Some(1.0), "{spec}");
    assert_eq!(spec["env"]["agent_margin_waiver"].as_f64(), Some(0.1), "{spec}");
    let first: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(staged.join("stage-1").join("spec.json")).unwrap()).unwrap();
    assert_eq!(first["train"]["distill_shield"].as_f64(), Some(0.0), "the first stage distils nothing: {first}");
    assert!(first["env"].get("agent_margin_waiver").is_none(), "the first stage waives nothing: {first}");
    // The whole run's curve: stage 1's lines, then the refinement's counted on.
    let lines = trainer::plot::read_run_metrics(&staged).unwrap();
    let seen: Vec<(u64, u64, usize)> = lines.iter().map(|l| (l.iteration, l.env_steps, l.agents)).collect();
    assert_eq!(seen, [(1, 200, 3), (2, 400, 3), (3, 600, 4), (4, 800, 4)]);
    assert!(lines.windows(2).all(|w| w[1].time_s >= w[0].time_s), "time runs on across the stages");

    // The same as two commands: the first stage alone, then --init-from it.
    let one = tmp("stage-one");
    let two = tmp("stage-two");
    let t = trainer()
        .args(["train"])
        .args(small)
        .args(quiet)
        .args(["--refine-env-steps", "0", "--out", one.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(t.status.success(), "{}", String::from_utf8_lossy(&t.stderr));
    let t = trainer()
        .args(["train"])
        .args(small)
        .args(quiet)
        .args(["--refine-env-steps", "0", "--agents", "4", "--margin-waived-at-goal", "--lr-decay"])
        .args(["--distill-shield", "1", "--agent-margin-waiver", "0.1"])
        .args(["--init-from", one.to_str().unwrap(), "--out", two.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(t.status.success(), "{}", String::from_utf8_lossy(&t.stderr));
    assert_eq!(last_checkpoint(&staged.join("stage-1")), last_checkpoint(&one), "stage 1 = the first command");
    let want = last_checkpoint(&two);
    assert_eq!(last_checkpoint(&staged), want, "stage 2 = the second command");

    // Stopped after 1 iteration (in stage 1), then after 2 more (across the boundary),
    // then resumed to the end: the same policy.
    let cut = tmp("staged-cut");
    let run = |extra: &[&str]| {
        let t = trainer()
            .args(["train"])
            .args(small)
            .args(quiet)
            .args(["--refine-env-steps", "400", "--refine-agents", "4", "--out", cut.to_str().unwrap()])
            .args(["--distill-shield", "1"])
            .args(extra)
            .output()
            .unwrap();
        assert!(t.status.success(), "{}", String::from_utf8_lossy(&t.stderr));
        String::from_utf8_lossy(&t.stderr).into_owned()
    };
    run(&["--max-iterations", "1"]);
    assert!(!cut.join("spec.json").exists(), "stopped in stage 1: no refinement begun");
    run(&["--resume", "--max-iterations", "2"]);
    let err = run(&["--resume"]);
    assert!(!err.contains("stage 1 of 2"), "stage 1 was over and is not run again: {err}");
    assert_eq!(last_checkpoint(&cut), want);
    // The folder without --resume is refused, as a run of one stage is.
    let (c, e) = run_err(&["train", "--preset", "transfer", "--out", cut.to_str().unwrap()]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("already holds a run"), "{e}");
    // A refinement of a flat-observation network is refused.
    let (c, e) = run_err(&["train", "--model", "rmappo", "--refine-env-steps", "400", "--out", cut.to_str().unwrap()]);
    assert_eq!(c, 2, "{e}");
    assert!(e.contains("only InforMARL's graph network"), "{e}");
    for d in [staged, one, two, cut] {
        let _ = std::fs::remove_dir_all(&d);
    }
}

/// The contact shield's settings from the command line (`--shield-settings`):
/// named in the JSON, in effect, and refused with a message naming the fault when
/// unknown, out of range or given without `--shield`.
#[test]
fn shield_settings_from_the_command_line() {
    let ckpt = concat!(env!("CARGO_MANIFEST_DIR"), "/assets/target-n3-trained.safetensors");
    let eval = |extra: &[&str]| {
        trainer()
            .args(["eval", "--checkpoint", ckpt, "--agents", "7", "--episodes", "20", "--json"])
            .args(extra)
            .output()
            .unwrap()
    };
    let json = |o: &std::process::Output| -> serde_json::Value {
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        serde_json::from_slice(&o.stdout).expect("one JSON object")
    };
    let default = json(&eval(&["--shield"]));
    assert_eq!(
        default["shield_settings"].as_str(),
        Some("agent_margin=0,goal_zone=0.15,crowd_radius=0.55,crowd_count=3,patience=4"),
        "{default}"
    );
    let wide = json(&eval(&["--shield", "--shield-settings", "goal_zone=0.3,patience=8"]));
    assert_eq!(
        wide["shield_settings"].as_str(),
        Some("agent_margin=0,goal_zone=0.3,crowd_radius=0.55,crowd_count=3,patience=8"),
        "{wide}"
    );
    // Other settings, other actions: the episodes' contacts differ.
    assert_ne!(default["col"], wide["col"], "{default} {wide}");
    // The defaults written out are the defaults.
    let same = json(&eval(&["--shield", "--shield-settings", default["shield_settings"].as_str().unwrap()]));
    assert_eq!(same, default);
    for (extra, says) in [
        (&["--shield", "--shield-settings", "zone=0.2"][..], "unknown shield setting `zone`"),
        (&["--shield", "--shield-settings", "goal_zone=-1"][..], "goal_zone must be positive"),
        (&["--shield-settings", "goal_zone=0.2"][..], "--shield"),
    ] {
        let o = eval(extra);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {err}");
        assert!(err.contains(says), "{extra:?}: {err}");
    }
}
