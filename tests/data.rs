//! Datasets: reproducible collection, exact reduction, integrity checks on load.

use std::path::Path;
use std::process::Command;

use exid::collect::{self, Kind};
use exid::data::omission::OmissionSpec;
use exid::data::{Dataset, sha256_file};
use exid::envs::Registry;
use exid::printer::Printer;

const QUIET: Printer = Printer { verbosity: exid::printer::Verbosity::Quiet };

fn collect_cartpole(out: &Path, seed: u64, steps: usize) -> Vec<collect::Collected> {
    let settings = collect::Settings { env: "CartPole-v1".into(), out: out.to_path_buf(), steps: Some(steps), seed, kinds: Kind::ALL.to_vec() };
    collect::collect(&Registry::load_default().unwrap(), &settings, &QUIET).unwrap()
}

mod common;
use common::exid;

#[test]
fn same_seed_gives_byte_identical_arrays_and_a_rerun_reuses_them() {
    let tmp = tempfile::tempdir().unwrap();
    let first = collect_cartpole(&tmp.path().join("a"), 5, 600);
    let second = collect_cartpole(&tmp.path().join("b"), 5, 600);
    let other = collect_cartpole(&tmp.path().join("c"), 6, 600);
    for ((a, b), c) in first.iter().zip(&second).zip(&other) {
        let file = |dir: &Path| sha256_file(&dir.join("transitions.npz")).unwrap();
        assert_eq!(file(&a.dir), file(&b.dir), "{:?}", a.kind);
        assert_ne!(file(&a.dir), file(&c.dir), "{:?}: another seed, other data", a.kind);
        assert_eq!(a.manifest.key, b.manifest.key);
        assert_eq!(a.manifest.counts.transitions, 600);
    }
    let again = collect_cartpole(&tmp.path().join("a"), 5, 600);
    assert!(again.iter().all(|c| c.cached), "the same recipe and seed reuse the datasets on disk");
    let replay = Dataset::load(&first[0].dir).unwrap().transitions;
    assert!(replay.terminated.iter().any(|t| *t), "CartPole episodes end by termination");
    assert!(*replay.truncated.last().unwrap(), "the budget's cut is marked truncated");
}

fn write_spec(dir: &Path, name: &str, body: &str) -> std::path::PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, format!("env = \"CartPole-v1\"\n{body}")).unwrap();
    path
}

#[test]
fn reduction_keeps_exactly_what_the_predicate_keeps_and_the_fraction_behaves() {
    let tmp = tempfile::tempdir().unwrap();
    let collected = collect_cartpole(&tmp.path().join("full"), 1, 2000);
    let parent = Dataset::load(&collected[0].dir).unwrap();
    let registry = Registry::load_default().unwrap();
    let features = |env: &str| Ok(registry.get(env)?.features.clone());
    // The independent computation: theta_dot is column 3.
    let expected: Vec<usize> = (0..parent.transitions.len()).filter(|&r| parent.transitions.observation(r)[3] > -0.1).collect();
    assert!(expected.len() > 100 && expected.len() < parent.transitions.len());

    let all = OmissionSpec::load(&write_spec(tmp.path(), "all.toml", "keep = \"theta_dot > -0.1\"\nfraction = 1.0\nmode = \"head\"\n"), features).unwrap();
    let exid::data::reduce::Reduced { manifest, transitions: reduced, .. } = exid::data::reduce::reduce(&parent, &all, &tmp.path().join("all")).unwrap();
    let kept: Vec<usize> = reduced.parent_index.clone().unwrap().iter().map(|&i| i as usize).collect();
    assert_eq!(kept, expected);
    for (row, &source) in kept.iter().enumerate() {
        assert_eq!(reduced.observation(row), parent.transitions.observation(source));
        assert_eq!(reduced.next_observation(row), parent.transitions.next_observation(source));
        assert_eq!(reduced.rewards[row], parent.transitions.rewards[source]);
    }
    assert_eq!(manifest.parent.unwrap().key, parent.manifest.key);
    assert_eq!(Dataset::load(&tmp.path().join("all")).unwrap().transitions, reduced, "what was written is what loads");

    let count = (0.1 * expected.len() as f64).floor() as usize;
    let spec = |name: &str, mode: &str, seed: u64| {
        let body = format!("keep = \"theta_dot > -0.1\"\nfraction = 0.1\nmode = \"{mode}\"\nseed = {seed}\n");
        OmissionSpec::load(&write_spec(tmp.path(), name, &body), features).unwrap()
    };
    let (head, _) = spec("head.toml", "head", 0).select(&parent.transitions);
    assert_eq!(head, expected[..count], "head mode keeps the first rows in file order");
    let (random0, kept_by_predicate) = spec("r0.toml", "random", 0).select(&parent.transitions);
    let (random0_again, _) = spec("r0b.toml", "random", 0).select(&parent.transitions);
    let (random1, _) = spec("r1.toml", "random", 1).select(&parent.transitions);
    assert_eq!(kept_by_predicate, expected.len());
    assert_eq!(random0.len(), count);
    assert_eq!(random0, random0_again, "the same seed draws the same subset");
    assert_ne!(random0, random1, "another seed, another subset");
    assert!(random0.windows(2).all(|w| w[0] < w[1]), "file order is kept");
    assert!(random0.iter().all(|r| expected.binary_search(r).is_ok()), "only predicate-kept rows");
    assert_ne!(random0, head, "random mode is not the head");
}

#[test]
fn tampered_truncated_misshaped_or_missing_files_are_rejected_clearly() {
    let tmp = tempfile::tempdir().unwrap();
    let collected = collect_cartpole(&tmp.path().join("full"), 2, 300);
    let source = &collected[1].dir;
    let copy = |name: &str| {
        let dir = tmp.path().join(name);
        std::fs::create_dir_all(&dir).unwrap();
        for file in ["manifest.json", "transitions.npz"] {
            std::fs::copy(source.join(file), dir.join(file)).unwrap();
        }
        dir
    };
    let rewrite_manifest = |dir: &Path, edit: &dyn Fn(&mut serde_json::Value)| {
        let path = dir.join("manifest.json");
        let mut manifest: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        edit(&mut manifest);
        std::fs::write(path, serde_json::to_string(&manifest).unwrap()).unwrap();
    };
    let error_of = |dir: &Path| {
        let output = exid(&["data", "verify", dir.to_str().unwrap()]);
        assert_eq!(output.status.code(), Some(2), "{}", dir.display());
        String::from_utf8_lossy(&output.stderr).into_owned()
    };

    let tampered = copy("tampered");
    let mut bytes = std::fs::read(tampered.join("transitions.npz")).unwrap();
    let middle = bytes.len() / 2;
    bytes[middle] ^= 0xff;
    std::fs::write(tampered.join("transitions.npz"), &bytes).unwrap();
    let message = error_of(&tampered);
    assert!(message.contains("tampered/transitions.npz: SHA-256 mismatch"), "{message}");

    let truncated = copy("truncated");
    let bytes = std::fs::read(truncated.join("transitions.npz")).unwrap();
    std::fs::write(truncated.join("transitions.npz"), &bytes[..bytes.len() / 3]).unwrap();
    assert!(error_of(&truncated).contains("SHA-256 mismatch"));
    // Even with a matching checksum, a truncated archive is refused as unreadable.
    let sha = sha256_file(&truncated.join("transitions.npz")).unwrap();
    rewrite_manifest(&truncated, &|m| m["files"]["transitions.npz"] = serde_json::json!(sha));
    let message = error_of(&truncated);
    assert!(message.contains("truncated/transitions.npz: not a readable npz archive"), "{message}");

    let misshaped = copy("misshaped");
    rewrite_manifest(&misshaped, &|m| m["counts"]["transitions"] = serde_json::json!(301));
    let message = error_of(&misshaped);
    assert!(message.contains("array 'observations' has shape (300, 4), expected [301, 4]"), "{message}");

    let missing_array = copy("missing-array");
    let python = exid::paths::venv().join("bin/python");
    let npz = missing_array.join("transitions.npz");
    let status = Command::new(python)
        .args(["-c", "import numpy as np, sys; d = dict(np.load(sys.argv[1])); d.pop('rewards'); np.savez(sys.argv[1], **d)"])
        .arg(&npz)
        .status()
        .unwrap();
    assert!(status.success());
    let sha = sha256_file(&npz).unwrap();
    rewrite_manifest(&missing_array, &|m| m["files"]["transitions.npz"] = serde_json::json!(sha));
    let message = error_of(&missing_array);
    assert!(message.contains("array 'rewards' is missing"), "{message}");

    // The metrics are typed: a missing one is an error naming the file and the field, not a NaN.
    let no_metric = copy("no-metric");
    rewrite_manifest(&no_metric, &|m| {
        m["metrics"].as_object_mut().unwrap().remove("saco");
    });
    let message = error_of(&no_metric);
    assert!(message.contains("no-metric/manifest.json: not a valid exid manifest: missing field `saco`"), "{message}");

    // So is the origin: a collection's record without its seed is refused with the field.
    let no_seed = copy("no-seed");
    rewrite_manifest(&no_seed, &|m| {
        m["origin"].as_object_mut().unwrap().remove("seed");
    });
    let message = error_of(&no_seed);
    assert!(message.contains("no-seed/manifest.json: not a valid exid manifest: origin: missing field `seed`"), "{message}");

    let no_file = copy("no-file");
    std::fs::remove_file(no_file.join("transitions.npz")).unwrap();
    assert!(error_of(&no_file).contains("array file is missing"));
    let no_manifest = copy("no-manifest");
    std::fs::remove_file(no_manifest.join("manifest.json")).unwrap();
    assert!(error_of(&no_manifest).contains("cannot read the manifest"));
    assert!(!error_of(&tmp.path().join("nowhere")).is_empty());
}

#[test]
fn an_omission_spec_naming_an_unknown_feature_is_rejected_with_its_line() {
    let tmp = tempfile::tempdir().unwrap();
    let collected = collect_cartpole(&tmp.path().join("full"), 3, 200);
    let spec = tmp.path().join("bad.toml");
    std::fs::write(&spec, "# a comment\nenv = \"CartPole-v1\"\nkeep = \"x > 0 and thetadot > -0.1\"\n").unwrap();
    let out = tmp.path().join("reduced");
    let output = exid(&["reduce", "--dataset", collected[0].dir.to_str().unwrap(), "--spec", spec.to_str().unwrap(), "--out", out.to_str().unwrap()]);
    assert_eq!(output.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&output.stderr);
    assert!(stderr.contains("bad.toml:3:19: unknown feature or binding 'thetadot'; did you mean 'theta_dot'?"), "{stderr}");
    assert!(!out.exists(), "nothing half-written");
}

#[test]
fn every_shipped_omission_spec_loads_against_its_environment() {
    let registry = Registry::load_default().unwrap();
    let mut count = 0;
    for family in std::fs::read_dir(exid::paths::envs_dir()).unwrap() {
        let dir = family.unwrap().path().join("omission");
        for file in std::fs::read_dir(&dir).into_iter().flatten() {
            let path = file.unwrap().path();
            let spec = OmissionSpec::load(&path, |env| Ok(registry.get(env)?.features.clone())).unwrap_or_else(|e| panic!("{e:#}"));
            assert_eq!(spec.fraction, 0.1, "{}", path.display());
            count += 1;
        }
    }
    assert!(count >= 24, "{count} specs");
}

#[test]
fn an_exported_minari_dataset_loads_back_with_the_same_arrays() {
    let tmp = tempfile::tempdir().unwrap();
    let collected = collect_cartpole(&tmp.path().join("full"), 4, 500);
    let expert = &collected[1].dir;
    let root = tmp.path().join("minari");
    let output = exid(&["data", "export", expert.to_str().unwrap(), "--format", "minari", "--out", root.to_str().unwrap(), "--id", "exid/test/expert-v0"]);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    // minari itself reads it.
    let python = exid::paths::venv().join("bin/python");
    let check = Command::new(python)
        .args(["-W", "ignore", "-c", "import minari, sys; d = minari.load_dataset('exid/test/expert-v0'); print(d.total_steps)"])
        .env("MINARI_DATASETS_PATH", &root)
        .output()
        .unwrap();
    assert_eq!(String::from_utf8_lossy(&check.stdout).trim(), "500", "{}", String::from_utf8_lossy(&check.stderr));
    let back = tmp.path().join("back");
    let output = exid(&["data", "import", "--id", "exid/test/expert-v0", "--root", root.to_str().unwrap(), "--env", "CartPole-v1", "--out", back.to_str().unwrap()]);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    assert_eq!(Dataset::load(&back).unwrap().transitions, Dataset::load(expert).unwrap().transitions);
}

#[test]
fn data_plot_draws_a_png_for_a_reduced_dataset() {
    let tmp = tempfile::tempdir().unwrap();
    let collected = collect_cartpole(&tmp.path().join("full"), 8, 500);
    let spec = exid::paths::envs_dir().join("classic/omission/cartpole-replay.toml");
    let reduced = tmp.path().join("reduced");
    assert!(exid(&["reduce", "--dataset", collected[0].dir.to_str().unwrap(), "--spec", spec.to_str().unwrap(), "--out", reduced.to_str().unwrap()]).status.success());
    let png = tmp.path().join("states.png");
    let output = exid(&["data", "plot", reduced.to_str().unwrap(), "--x", "theta", "--y", "theta_dot", "--out", png.to_str().unwrap()]);
    assert!(output.status.success(), "{}", String::from_utf8_lossy(&output.stderr));
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    assert!(bytes.len() > 10_000, "a real figure, {} bytes", bytes.len());
}

// Property test: a dataset whose array file was damaged in any bytes, with its checksum made to
// match (so only the loader's own checks stand in the way), loads or is refused, never panics.
mod properties {
    use proptest::prelude::*;
    use sha2::{Digest, Sha256};

    fn damaged(source: &std::path::Path, dir: &std::path::Path, flips: &[(usize, u8)], cut: Option<usize>) {
        std::fs::create_dir_all(dir).unwrap();
        let mut bytes = std::fs::read(source.join("transitions.npz")).unwrap();
        for &(at, value) in flips {
            let at = at % bytes.len();
            bytes[at] = value;
        }
        if let Some(cut) = cut {
            bytes.truncate(cut % bytes.len());
        }
        std::fs::write(dir.join("transitions.npz"), &bytes).unwrap();
        let mut manifest: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(source.join("manifest.json")).unwrap()).unwrap();
        manifest["files"]["transitions.npz"] = serde_json::json!(hex::encode(Sha256::digest(&bytes)));
        std::fs::write(dir.join("manifest.json"), manifest.to_string()).unwrap();
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 64, ..ProptestConfig::default() })]

        #[test]
        fn damaged_array_files_load_or_are_refused_without_a_panic(
            flips in proptest::collection::vec((any::<usize>(), any::<u8>()), 1..12),
            cut in proptest::option::of(any::<usize>()),
        ) {
            static SOURCE: std::sync::OnceLock<(tempfile::TempDir, std::path::PathBuf)> = std::sync::OnceLock::new();
            let (_, source) = SOURCE.get_or_init(|| {
                let tmp = tempfile::tempdir().unwrap();
                let collected = super::collect_cartpole(&tmp.path().join("full"), 2, 300);
                let dir = collected[0].dir.clone();
                (tmp, dir)
            });
            let tmp = tempfile::tempdir().unwrap();
            let dir = tmp.path().join("damaged");
            damaged(source, &dir, &flips, cut);
            if let Err(error) = exid::data::Dataset::load(&dir) {
                prop_assert_eq!(exid::error::exit_code(&error), 2, "{:#}", error);
            }
        }
    }
}

/// BVE's next actions and MCE's returns-to-go of a reduced dataset are its parent's episodes',
/// row by row through parent_index; a missing parent is refused by name.
#[test]
fn a_reduced_datasets_behaviour_columns_come_from_its_parents_episodes() {
    use exid::data::behaviour::BehaviourEpisodes;
    let tmp = tempfile::tempdir().unwrap();
    let collected = collect_cartpole(&tmp.path().join("full"), 2, 1500);
    let parent = Dataset::load(&collected[0].dir).unwrap();
    let registry = Registry::load_default().unwrap();
    let features = |env: &str| Ok(registry.get(env)?.features.clone());
    let spec = OmissionSpec::load(&write_spec(tmp.path(), "half.toml", "keep = \"theta_dot > -0.1\"\nfraction = 0.5\nmode = \"random\"\nseed = 3\n"), features).unwrap();
    exid::data::reduce::reduce(&parent, &spec, &tmp.path().join("half")).unwrap();
    let reduced = Dataset::load(&tmp.path().join("half")).unwrap();

    let whole = BehaviourEpisodes::of(&parent).unwrap().columns(0.99);
    let columns = BehaviourEpisodes::of(&reduced).unwrap().columns(0.99);
    let rows = reduced.transitions.parent_index.clone().unwrap();
    assert!(rows.len() > 100 && rows.windows(2).any(|w| w[1] != w[0] + 1), "the reduction leaves gaps");
    for (i, &r) in rows.iter().enumerate() {
        let r = r as usize;
        assert_eq!((columns.next_action[i], columns.has_next[i], columns.return_to_go[i]), (whole.next_action[r], whole.has_next[r], whole.return_to_go[r]));
    }
    // Independently: a parent row's next action is the next row's, inside an episode.
    let t = &parent.transitions;
    let actions = match &t.actions {
        exid::data::Actions::Discrete(a) => a.clone(),
        _ => unreachable!(),
    };
    for r in 0..t.len() - 1 {
        let inside = !t.terminated[r] && !t.truncated[r] && !t.episode_starts[r + 1];
        assert_eq!(whole.has_next[r], inside, "row {r}");
        if inside {
            assert_eq!(whole.next_action[r], actions[r + 1]);
            let expected = t.rewards[r] as f64 + 0.99 * whole.return_to_go[r + 1] as f64;
            assert!((whole.return_to_go[r] as f64 - expected).abs() < 1e-4, "row {r}");
        }
    }

    std::fs::rename(&collected[0].dir, tmp.path().join("moved")).unwrap();
    let message = format!("{:#}", BehaviourEpisodes::of(&reduced).unwrap_err());
    assert!(message.contains("its parent dataset") && message.contains("is not there"), "{message}");
}

#[test]
fn exid_datasets_makes_every_shipped_dataset_with_its_manifest_plot_and_summary_and_a_rerun_reuses_them() {
    let tmp = tempfile::tempdir().unwrap();
    let (work, out) = (tmp.path().join("work"), tmp.path().join("results"));
    let args = ["datasets", "CartPole-v1", "--steps", "1500", "--work", work.to_str().unwrap(), "--out", out.to_str().unwrap()];
    let first = exid(&args);
    assert!(first.status.success(), "{}", common::text(&first.stderr));
    assert!(common::text(&first.stdout).contains("CartPole-v1: 8 datasets"), "{}", common::text(&first.stdout));
    let env = out.join("CartPole-v1");
    for kind in ["expert", "mixed", "noisy", "random", "replay"] {
        assert_eq!(std::fs::read(env.join("full").join(kind).join("manifest.json")).unwrap(), std::fs::read(work.join("CartPole-v1/full").join(kind).join("manifest.json")).unwrap());
    }
    for kind in ["expert", "noisy", "replay"] {
        let reduced = env.join(format!("reduced-{kind}"));
        assert!(reduced.join("states.png").metadata().unwrap().len() > 1000, "{kind}");
        let manifest = common::json(&reduced.join("manifest.json"));
        assert!(manifest["parent"]["path"].as_str().unwrap().ends_with(&format!("full/{kind}")), "{manifest}");
    }
    let summary = common::read(&env.join("summary.txt"));
    let sections: Vec<&str> = summary.lines().filter(|l| l.starts_with("== ")).collect();
    assert_eq!(sections, ["== expert", "== mixed", "== noisy", "== random", "== replay", "== reduced-expert", "== reduced-noisy", "== reduced-replay"]);
    assert_eq!(summary.matches("omitted      ").count(), 3, "{summary}");
    let index = common::read(&out.join("README.md"));
    let seconds = common::read(&env.join("collect-seconds.txt"));
    assert!(index.contains(&format!("| CartPole-v1 | {} |", seconds.trim())), "{index}");

    let manifests = |dir: &Path| -> Vec<Vec<u8>> { ["full/replay", "reduced-replay"].iter().map(|d| std::fs::read(dir.join(d).join("manifest.json")).unwrap()).collect() };
    let before = manifests(&work.join("CartPole-v1"));
    let again = exid(&args);
    assert!(again.status.success() && common::text(&again.stdout).contains("data reused"), "{}", common::text(&again.stdout));
    assert_eq!(manifests(&work.join("CartPole-v1")), before, "a rerun reuses the data it made");
    assert_eq!(common::read(&env.join("collect-seconds.txt")), seconds, "a reuse is not timed as a make");
}

#[test]
fn exid_datasets_refuses_an_environment_without_shipped_datasets_and_writes_nothing() {
    let tmp = tempfile::tempdir().unwrap();
    let (work, out) = (tmp.path().join("work"), tmp.path().join("results"));
    for (env, expected) in [("simglucose-adult002-v0", "ships no omission specs"), ("CartPole-v9", "unknown environment 'CartPole-v9'")] {
        // The valid one first: nothing of it may be written either.
        let output = exid(&["datasets", "CartPole-v1", env, "--work", work.to_str().unwrap(), "--out", out.to_str().unwrap()]);
        assert_eq!(output.status.code(), Some(2), "{}", common::text(&output.stderr));
        assert!(common::text(&output.stderr).starts_with("exid: ") && common::text(&output.stderr).contains(expected), "{}", common::text(&output.stderr));
        assert!(!work.exists() && !out.exists());
    }
    std::fs::write(tmp.path().join("a-file"), "").unwrap();
    let output = exid(&["datasets", "CartPole-v1", "--work", work.to_str().unwrap(), "--out", tmp.path().join("a-file").to_str().unwrap()]);
    assert_eq!(output.status.code(), Some(2), "{}", common::text(&output.stderr));
    assert!(common::text(&output.stderr).contains("exists and is not a folder") && !work.exists(), "{}", common::text(&output.stderr));
}

#[test]
fn every_shipped_omission_spec_is_for_its_environment_and_names_the_kind_it_reduces() {
    let registry = Registry::load_default().unwrap();
    let shipping: Vec<&str> = registry.specs().filter(|s| !s.omission.is_empty()).map(|s| s.id.as_str()).collect();
    assert_eq!(shipping.len(), 9, "{shipping:?}");
    for spec in registry.specs().filter(|s| !s.omission.is_empty()) {
        exid::jobs::datasets::shipped(&registry, spec).unwrap_or_else(|e| panic!("{}: {e:#}", spec.id));
        assert!(spec.map.is_some(), "{}: a map for the plots", spec.id);
    }
    // Every spec file shipped is one the registry lists, so `exid datasets` makes it.
    let listed: std::collections::BTreeSet<&Path> = registry.specs().flat_map(|s| s.omission.iter().map(|p| p.as_path())).collect();
    for family in std::fs::read_dir(exid::paths::envs_dir()).unwrap() {
        for file in std::fs::read_dir(family.unwrap().path().join("omission")).into_iter().flatten() {
            let path = file.unwrap().path();
            assert!(listed.contains(path.as_path()), "{} is in no registry entry's `omission`", path.display());
        }
    }
}

#[test]
fn an_omission_spec_for_a_kind_the_behaviour_does_not_make_is_refused_before_anything_is_made() {
    // simglucose's data comes from a fixed controller, which has no replay buffer.
    let registry = Registry::load_default().unwrap();
    let mut spec = registry.get("simglucose-adult001-v0").unwrap().clone();
    let dir = tempfile::tempdir().unwrap();
    let replay = dir.path().join("hyperglycaemia-replay.toml");
    std::fs::copy(spec.family_dir.join("omission/hyperglycaemia-expert.toml"), &replay).unwrap();
    spec.omission = vec![replay.clone()];
    let error = exid::jobs::datasets::shipped(&registry, &spec).err().expect("refused");
    let message = format!("{error:#}");
    assert!(message.contains(&format!("{}: reduces replay data, which simglucose-adult001-v0's behaviour does not make", replay.display())), "{message}");
    assert_eq!(exid::error::exit_code(&error), 2, "bad input");
}
