//! The same seed gives the same bits on every x86-64 CPU with AVX2 and FMA (`numerics`): a small
//! collection (online DQN, so libtorch's products and reductions make the data) and a few hundred
//! CQL and ExID updates on it, whose SHA-256 are committed here. A machine whose libtorch, MKL or
//! numpy computes otherwise fails this test instead of silently producing other tables.
//!
//! The hashes change when the code changes what it computes (a new default, a new stream): then
//! rerun `cargo test --release --test golden -- --nocapture`, check that the change is intended,
//! and paste the printed values here, saying why in the commit.

use std::path::Path;
use std::process::Command;

use sha2::{Digest, Sha256};

const COLLECTED: &str = "f3a94268d14b5def29b4285b2b8a9b6da10eba7cf6907f96816101ccabd3f6ed";
const CQL_STATE: &str = "7c861fb77c802087eb4a8365142a5cde625a377cd6816edda7492b405c6134d5";
const EXID_STATE: &str = "4e8833d24a71447b9846c9fb7b5015ced91f9fd9960c4223780c4de1e84cbae8";

fn exid(args: &[&str], cwd: &Path) -> String {
    let output = Command::new(env!("CARGO_BIN_EXE_exid")).args(args).current_dir(cwd).env_remove("EXID_NUMERICS").output().unwrap();
    assert!(output.status.success(), "exid {}: {}", args.join(" "), String::from_utf8_lossy(&output.stderr));
    String::from_utf8_lossy(&output.stdout).into_owned()
}

fn sha256(path: &Path) -> String {
    hex::encode(Sha256::digest(std::fs::read(path).unwrap()))
}

#[test]
fn a_seed_gives_the_committed_bits() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let base = tmp.path();
    exid(&["collect", "--env", "CartPole-v1", "--steps", "3000", "--kinds", "replay", "--seed", "7", "--out", "collected"], base);
    let settings = base.join("golden.toml");
    std::fs::write(&settings, "[train]\nsteps = 300\nlog_every = 100\neval_every = 300\neval_episodes = 2\ncheckpoint_every = 300\nunit_steps = 10\n\n[algo.exid]\nwarm_start = 10\nupdate_every = 5\n").unwrap();
    let settings = settings.to_str().unwrap();
    exid(&["train", "--algo", "cql", "--dataset", "collected/replay", "--config", settings, "--seed", "1", "--out", "cql"], base);
    let rules = root.join("envs/classic/rules/cartpole-teacher.rules");
    let coverage = root.join("envs/classic/rules/cartpole-coverage.rules");
    exid(&["teacher", "--rules", rules.to_str().unwrap(), "--dataset", "collected/replay", "--out", "teacher", "--epochs", "3", "--episodes", "0"], base);
    exid(&["train", "--algo", "exid", "--dataset", "collected/replay", "--config", settings, "--teacher", "teacher", "--rules", coverage.to_str().unwrap(), "--seed", "1", "--out", "exid"], base);

    let manifest: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(base.join("collected/replay/manifest.json")).unwrap()).unwrap();
    assert_eq!(manifest["provenance"]["numerics"]["mode"], "portable", "the default path is the portable one");
    let run: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(base.join("cql/run.json")).unwrap()).unwrap();
    assert_eq!(run["provenance"]["numerics"]["mode"], "portable");

    let found = [
        ("COLLECTED", sha256(&base.join("collected/replay/transitions.npz"))),
        ("CQL_STATE", sha256(&base.join("cql/checkpoint/state.safetensors"))),
        ("EXID_STATE", sha256(&base.join("exid/checkpoint/state.safetensors"))),
    ];
    for (name, value) in &found {
        println!("const {name}: &str = \"{value}\";");
    }
    let cpu = std::fs::read_to_string("/proc/cpuinfo").ok().and_then(|t| t.lines().find(|l| l.starts_with("model name")).map(str::to_string)).unwrap_or_default();
    assert_eq!(
        [&found[0].1, &found[1].1, &found[2].1],
        [COLLECTED, CQL_STATE, EXID_STATE],
        "this machine ({cpu}) computes other bits than the committed ones under the portable path: either the code changed what it \
         computes (then update the constants, saying why) or this CPU's arithmetic differs from the machine's that committed them \
         (then results made here will not reproduce there; see harness/src/numerics.rs)"
    );
}
