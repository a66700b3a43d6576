"""Replays NeoRL-2's 7 recorded Sales Promotion episodes through the port, fed with the recorded
draws, and checks every hidden state, observation and reward, and the user model's test vectors.
Run by tests/envs.rs with the adapter's path and the reference file; raises AssertionError with
the episode, day and field on the first mismatch."""

import collections
import importlib.util
import sys

import numpy as np


def load_adapter(path):
    spec = importlib.util.spec_from_file_location("salespromotion_adapter_test", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


WORST = {}


def close(name, got, expected, tolerance, where):
    got, expected = np.asarray(got, dtype=np.float64), np.asarray(expected, dtype=np.float64)
    assert got.shape == expected.shape, f"{where} {name}: shape {got.shape}, expected {expected.shape}"
    error = np.max(np.abs(got - expected)) if got.size else 0.0
    WORST[name] = max(WORST.get(name, 0.0), error)
    assert error <= tolerance, f"{where} {name}: off by {error:.3g} (tolerance {tolerance}); got {got.ravel()[:6]}, expected {expected.ravel()[:6]}"
    return error


# The spec's float32 tolerance, 1e-6; the fee's standard deviation exp(log sigma) gets 2e-6 because
# exp magnifies the reference's own float32 rounding: a float64 evaluation of the same weights is
# 1.26e-6 from the reference there (input 15), as the port's float32 one is 1.31e-6.
NETWORK_TOLERANCE = {"do_probs": 1e-6, "order_probs": 1e-6, "fee_mean": 1e-6, "fee_std": 2e-6}


def check_network(adapter, reference):
    model = adapter.shared()["model"]
    worst = 0.0
    for row, state in enumerate(reference["net_in"]):
        do, order, mean, std = model(state)
        for name, got in (("do_probs", do), ("order_probs", order), ("fee_mean", mean), ("fee_std", std)):
            worst = max(worst, close(name, got, reference[f"net_{name}"][row], NETWORK_TOLERANCE[name], f"network input {row}"))
    return worst


def replay(adapter, reference, index):
    recorded = {key[len(f"ep{index}_"):]: reference[key] for key in reference.files if key.startswith(f"ep{index}_")}
    where = f"episode {index} ({reference['episode_names'][index]})"
    env = adapter.SalesPromotion(replay=recorded)
    _, info = env.reset(seed=int(recorded["reset_seed"]))
    assert info["user"] == int(recorded["user_index"]), f"{where}: user {info['user']}, expected {int(recorded['user_index'])}"
    simulator = env.simulator
    close("state18_init", simulator.s, recorded["state18_init"], 0, where)
    close("obs[0]", simulator.obs, recorded["obs"][0], 0, where)
    simulator.trace = collections.defaultdict(list)
    for day, action in enumerate(recorded["actions"]):
        at = f"{where} day {day}"
        _, reward, terminated, truncated, info = env.step(action)
        assert not terminated and not truncated, at
        close("reward", reward, recorded["reward"][day], 0, at)
        close("bonus", info["bonus"], recorded["bonus"][day], 0, at)
        close("obs", simulator.obs, recorded["obs"][day + 1], 0, at)
        close("coupons given", simulator.given, recorded["obs"][day + 1][6], 0, at)
        for name in ("state18_pre", "state18_post"):
            close(name, simulator.trace[name][day], recorded[name][day], 0, at)
        for name in ("do_probs", "order_probs", "fee_mean", "fee_std", "user_action_net", "member"):
            close(name, simulator.trace[name][day], recorded[name][day], NETWORK_TOLERANCE.get(name, 0), at)
    asked = simulator.draws.asked_bernoulli
    assert [d for d, _ in asked] == list(recorded["bern_step"]), f"{where}: Bernoulli draws on days {[d for d, _ in asked]}, recorded {list(recorded['bern_step'])}"
    close("Bernoulli probabilities", [p for _, p in asked], recorded["bern_p"], 0, where)
    assert simulator.draws.asked_normal == list(recorded["randn_step"]), f"{where}: normal draws on days {simulator.draws.asked_normal}, recorded {list(recorded['randn_step'])}"
    return len(recorded["actions"])


def check_users(adapter, reference):
    users = adapter.shared()["users"]
    assert np.array_equal(np.concatenate([users["train"], users["val"]]), reference["numbers_shuffled"]), "the user order differs"
    table = reference["train_user_by_seed"]
    for seed in list(range(0, 200)) + list(range(9800, 10000)):
        got = adapter._episode_user(seed, users["train"])
        assert got == table[seed], f"reset seed {seed}: user {got}, expected {table[seed]}"


def check_val_statistics(adapter, reference, users=200):
    """The port's seeded draws against NeoRL-2's own val-mode runs (recorded as aggregates): for
    each recorded fixed action, `users` of the same validation users each play one episode; the
    mean return must lie within 4 standard errors of the recorded mean over those users (the two
    samples are independent draws of the same users). Returns the z scores."""
    scores = {}
    for j, name in enumerate(reference["val_names"]):
        action = np.asarray(reference[f"val{j}_action"], dtype=np.float32)
        who = np.asarray(reference[f"val{j}_user_index"])[:users]
        recorded = np.asarray(reference[f"val{j}_return_per_user"], dtype=np.float64)[:users]
        env = adapter.SalesPromotion(users="val")
        returns = []
        for episode, user in enumerate(who):
            env.reset(seed=10_000 + episode, options={"user": int(user)})
            returns.append(sum(env.step(action)[1] for _ in range(adapter.DAYS)))
        returns = np.asarray(returns)
        se = np.sqrt(returns.var(ddof=1) / users + recorded.var(ddof=1) / users)
        z = (returns.mean() - recorded.mean()) / se
        assert abs(z) < 4, f"val episode {j} ({name}, action {action.tolist()}): port mean {returns.mean():.1f}, NeoRL-2 {recorded.mean():.1f} over the same {users} users (z = {z:.1f})"
        scores[f"{j}:{name}"] = round(float(z), 2)
    return scores


def main(adapter_path, reference_path):
    adapter = load_adapter(adapter_path)
    reference = np.load(reference_path)
    check_users(adapter, reference)
    worst = check_network(adapter, reference)
    days = sum(replay(adapter, reference, i) for i in range(len(reference["episode_names"])))
    scores = check_val_statistics(adapter, reference)
    return f"7 episodes, {days} days replayed; network within {worst:.2g}; val-mode z scores {scores}"


if __name__ == "__main__":
    print(main(sys.argv[1], sys.argv[2]))
