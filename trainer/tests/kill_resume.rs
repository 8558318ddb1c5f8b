//! kill -9 during training loses at most the work since the last checkpoint,
//! and `--resume` finishes the run.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

#[test]
fn sigkill_then_resume_finishes_the_run() {
    let out = std::env::temp_dir().join(format!("informarl-kill-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let o = out.to_str().unwrap().to_string();
    let args = [
        "train",
        "--agents",
        "2",
        "--obstacles",
        "1",
        "--worlds",
        "16",
        "--env-steps",
        "8000",
        "--num-mini-batch",
        "4",
        "--ppo-epochs",
        "2",
        "--eval-episodes",
        "4",
        "--checkpoint-every",
        "1",
        "--quiet",
        "--out",
        &o,
    ];
    let mut child = Command::new(env!("CARGO_BIN_EXE_trainer"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Wait (with a deadline) until two checkpoints exist, then kill without warning.
    let deadline = Instant::now() + Duration::from_secs(120);
    let ckpt2 = trainer::ckpt::path_for(&out, 2);
    while !ckpt2.exists() {
        assert!(Instant::now() < deadline, "no checkpoint within 120 s");
        if let Some(st) = child.try_wait().unwrap() {
            panic!("trainer exited early: {st}");
        }
        std::thread::sleep(Duration::from_millis(20));
    }
    child.kill().unwrap(); // SIGKILL on Unix
    child.wait().unwrap();
    let saved = trainer::ckpt::latest(&out).unwrap().expect("a checkpoint survives the kill");
    let saved_iter = trainer::ckpt::load(&saved).unwrap().iteration;
    assert!(saved_iter >= 2);

    let mut resume_args: Vec<&str> = args.to_vec();
    resume_args.push("--resume");
    let r = Command::new(env!("CARGO_BIN_EXE_trainer")).args(&resume_args).output().unwrap();
    assert!(r.status.success(), "resume failed: {}", String::from_utf8_lossy(&r.stderr));
    let lines = trainer::plot::read_metrics(&out).unwrap();
    // 8000 / (16 * 25) = 20 iterations, each logged exactly once.
    assert_eq!(lines.len(), 20);
    for (k, l) in lines.iter().enumerate() {
        assert_eq!(l.iteration, k as u64 + 1);
    }
    let _ = std::fs::remove_dir_all(&out);
}
