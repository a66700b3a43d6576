//! The same seed gives the same bits on every x86-64 CPU with AVX2 and FMA (`numerics`): a small
//! collection (online DQN, so libtorch's products and reductions make the data) and a few hundred
//! CQL and ExID updates on it, whose SHA-256 are committed here. A machine whose libtorch, MKL or
//! numpy computes otherwise fails this test instead of silently producing other tables.
//!
//! One exception is known and not yet explained: the AVX-512 Intel Xeon (Sapphire Rapids) this
//! test was first run on computes other bits than the AMD EPYC (AVX2) that holds the reference,
//! even with ATen's scalar kernels (emulators are no help: qemu's emulated Haswell and EPYC-Rome
//! agree with each other and with neither real CPU). Its bits are
//! committed as [`AVX512_XEON`] and accepted on AVX-512 machines, with a note; when a machine does
//! not give the reference bits, the test also collects under a few extra controls and prints
//! which of them, if any, bring the reference bits, which is the experiment that finds the cause.
//!
//! The hashes change when the code changes what it computes (a new default, a new stream): then
//! rerun `cargo test --release --test golden -- --nocapture`, check that the change is intended,
//! and paste the printed values into the entry of this machine's kind, saying why in the commit.
//! The other kind's entry is then stale until a machine of that kind prints its new values.

mod common;

use std::path::Path;

use sha2::{Digest, Sha256};

struct Bits {
    made_on: &'static str,
    collected: &'static str,
    cql_state: &'static str,
    exid_state: &'static str,
}

/// The reference, made on an AMD EPYC (AVX2, no AVX-512).
const REFERENCE: Bits = Bits {
    made_on: "AMD EPYC, AVX2 without AVX-512 (2026-12-16)",
    collected: "231f5eb72189c79918db2c55d10087b705c42dfa81b125f496337fb3413c4e9d",
    cql_state: "8095838deb0ac34c0742ac74eec865374e9c9c2e7cb3c2c0a876ffe722db0fc4",
    exid_state: "6ac2f5ee88c6cecdd513c37a9f925d2a4d0fa0581ff972ebf72957337ffb971d",
};

/// The known exception (see the module comment).
const AVX512_XEON: Bits = Bits {
    made_on: "Intel Xeon (Sapphire Rapids), AVX-512 (2026-12-15)",
    collected: "f3a94268d14b5def29b4285b2b8a9b6da10eba7cf6907f96816101ccabd3f6ed",
    cql_state: "7c861fb77c802087eb4a8365142a5cde625a377cd6816edda7492b405c6134d5",
    exid_state: "4e8833d24a71447b9846c9fb7b5015ced91f9fd9960c4223780c4de1e84cbae8",
};

const COLLECT: &[&str] = &["collect", "--env", "CartPole-v1", "--steps", "3000", "--kinds", "replay", "--seed", "7"];

/// `exid ARGS` in `cwd` on its default (portable) numerical path, which must succeed; its stdout.
fn exid(args: &[&str], cwd: &Path) -> String {
    let output = common::command().args(args).current_dir(cwd).env_remove("EXID_NUMERICS").output().unwrap();
    assert!(output.status.success(), "exid {}: {}", args.join(" "), common::text(&output.stderr));
    common::text(&output.stdout)
}

fn sha256(path: &Path) -> String {
    hex::encode(Sha256::digest(std::fs::read(path).unwrap()))
}

fn has_avx512() -> bool {
    std::arch::is_x86_feature_detected!("avx512f")
}

/// Collects the golden dataset natively with the portable controls plus `extra`, and says
/// whether that gives the reference bits: the controls that do are where this machine escapes.
fn collect_with(extra: &[(&str, &str)], cwd: &Path, name: &str) -> String {
    let mut command = common::command();
    command.args(COLLECT).args(["--out", name]).current_dir(cwd).env("EXID_NUMERICS", "native");
    command.envs(exid::numerics::PORTABLE.iter().copied());
    command.envs(extra.iter().copied());
    let output = command.output().unwrap();
    assert!(output.status.success(), "collect with {extra:?}: {}", String::from_utf8_lossy(&output.stderr));
    sha256(&cwd.join(name).join("replay/transitions.npz"))
}

fn experiment(cwd: &Path) -> String {
    let variants: &[(&str, &[(&str, &str)])] = &[
        ("portable controls only", &[]),
        ("+ MKL_ENABLE_INSTRUCTIONS=AVX2", &[("MKL_ENABLE_INSTRUCTIONS", "AVX2")]),
        ("+ MKL_ENABLE_INSTRUCTIONS=SSE4_2", &[("MKL_ENABLE_INSTRUCTIONS", "SSE4_2")]),
        ("+ MKL_CBWR=COMPATIBLE,STRICT", &[("MKL_CBWR", "COMPATIBLE,STRICT")]),
        ("+ ATEN_CPU_CAPABILITY=default", &[("ATEN_CPU_CAPABILITY", "default")]),
        ("+ GLIBC_TUNABLES without AVX-512", &[("GLIBC_TUNABLES", "glibc.cpu.hwcaps=-AVX512F,-AVX512VL,-AVX512BW,-AVX512DQ,-AVX512CD")]),
    ];
    let mut lines = Vec::new();
    for (index, (label, extra)) in variants.iter().enumerate() {
        let hash = collect_with(extra, cwd, &format!("experiment-{index}"));
        let verdict = if hash == REFERENCE.collected {
            "the reference bits"
        } else if hash == AVX512_XEON.collected {
            "the known AVX-512 bits"
        } else {
            "other bits"
        };
        lines.push(format!("  {label}: {} ({verdict})", &hash[..16]));
    }
    lines.join("\n")
}

#[test]
fn a_seed_gives_the_committed_bits() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent().unwrap();
    let tmp = tempfile::tempdir().unwrap();
    let base = tmp.path();
    let collect: Vec<&str> = COLLECT.iter().copied().chain(["--out", "collected"]).collect();
    exid(&collect, base);
    let settings = base.join("golden.toml");
    // The gate pinned to the authors' setting (the default), so that a change of default does not
    // move the committed bits of both CPU kinds (no AVX-512 Xeon is at hand to print new ones).
    let config = "[train]\nsteps = 300\nlog_every = 100\neval_every = 300\neval_episodes = 2\ncheckpoint_every = 300\nunit_steps = 10\n\n\
                  [algo.exid]\nwarm_start = 10\nupdate_every = 5\nregularize_when_critic_prefers_own = false\n";
    std::fs::write(&settings, config).unwrap();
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
        sha256(&base.join("collected/replay/transitions.npz")),
        sha256(&base.join("cql/checkpoint/state.safetensors")),
        sha256(&base.join("exid/checkpoint/state.safetensors")),
    ];
    println!("collected: \"{}\",\ncql_state: \"{}\",\nexid_state: \"{}\",", found[0], found[1], found[2]);
    let matches = |bits: &Bits| found == [bits.collected, bits.cql_state, bits.exid_state];
    if matches(&REFERENCE) {
        return;
    }
    let cpu = std::fs::read_to_string("/proc/cpuinfo").ok().and_then(|t| t.lines().find(|l| l.starts_with("model name")).map(str::to_string)).unwrap_or_default();
    let experiment = experiment(base);
    if has_avx512() && matches(&AVX512_XEON) {
        println!(
            "note: this AVX-512 machine ({cpu}) computes the known exception's bits ({}), not the reference's ({}): \
             results made here reproduce on such machines only. Extra controls tried:\n{experiment}",
            AVX512_XEON.made_on, REFERENCE.made_on
        );
        return;
    }
    panic!(
        "this machine ({cpu}) computes other bits than the committed ones under the portable path: either the code changed \
         what it computes (then update the constants, saying why) or this CPU's arithmetic differs from that of the machines \
         that committed them (then results made here will not reproduce there; see harness/src/numerics.rs). Extra controls tried \
         on the collection:\n{experiment}"
    );
}
