//! `world-server render --checkpoint`: a policy checkpoint acts; a bad one is refused with exit 2.

use std::collections::BTreeMap;
use std::process::Command;

#[test]
fn render_with_a_checkpoint_writes_a_gif_and_refuses_a_bad_one() {
    let dir = std::env::temp_dir().join(format!("ws-render-ckpt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let cfg = policy::ModelConfig::default();
    let (actor, critic) = policy::init_params(&cfg, 4);
    let ck = policy::checkpoint::Checkpoint {
        config: cfg,
        actor,
        critic,
        extra: BTreeMap::new(),
        meta: serde_json::Value::Null,
    };
    let path = dir.join("p.safetensors");
    policy::checkpoint::save(&path, &ck).unwrap();
    let gif = dir.join("ep.gif");
    let o = Command::new(env!("CARGO_BIN_EXE_world-server"))
        .args(["render", "--checkpoint", path.to_str().unwrap(), "--out", gif.to_str().unwrap(), "--size", "64"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(&std::fs::read(&gif).unwrap()[..3], b"GIF");

    let bogus = dir.join("bogus.safetensors");
    std::fs::write(&bogus, b"no").unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_world-server"))
        .args(["render", "--checkpoint", bogus.to_str().unwrap(), "--out", gif.to_str().unwrap()])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("checkpoint") && !err.contains("panicked"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
