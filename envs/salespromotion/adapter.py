"""Sales Promotion (NeoRL-2's `Salespromotion`), ported: a platform hands one user coupons for 50
days; a learned user model (five MLP ensembles) plus hand-written rules decide how much they order.

The port follows `spec/salespromotion.md` (NeoRL-2 at b50d91d0) step by step: the action scaling
and the 100-coupon budget (section 2), the 18-value hidden user state (3), one day (4), the user
model (5), the observation and reward (7). Every upstream quirk is kept (section 9) except the two
the spec marks fixable, fixed here:
1. Upstream draws from torch's and numpy's global RNGs, which it never seeds, so an episode
   repeats only if the caller seeds both. Here every draw (the five members' samples, the member
   pick, the rules' Bernoullis and normal) comes from one numpy PCG64 stream per episode, seeded
   by the episode seed.
2. Upstream `reset(seed=None)` picks a user from fresh OS entropy. Here it continues the seeded
   stream: the next episode seed comes from a stream seeded at the last seeded reset.
Upstream also rebuilds the simulator and reloads the weights at every reset; the port loads them
once per process and checks their sha256 (data/README.md).

Users: `user = N` (config) plays user N (0 to 9999, rows of the initial states) in every episode.
Otherwise reset(seed=S) in the `train` users' mode (the default) picks the user as upstream does for
S < 2^32: train_users[RandomState(S).permutation(5000)[0]]; larger seeds seed RandomState by their
32-bit words. `users = "val"` picks among the 5000 validation users the same way (upstream's val
mode steps all of them at once; here each episode is one of them, so held-out users can evaluate).

Speed: the 15 networks of the user model run as one stacked float32 product per layer (see
UserModel), the day's rules and state update in Python floats: about 5,000 steps/s on one core,
most of it the network, whose 2.6 MB of weights are streamed from memory every day. Replay mode (`replay=` a recorded
episode's draws) consumes recorded draws instead of the RNG: the tests replay NeoRL-2's own
recorded episodes with it.
"""

import hashlib
import json
import math
from pathlib import Path

import gymnasium as gym
import numpy as np

DATA = Path(__file__).resolve().parent / "data"
CHECKSUMS = {
    "user_model.npz": "d17152ecaef20ca568e9ee4d681fbb0bc82525df6dfa55f0ac87bc52cb386f28",
    "test_initial_states_10000_people.npy": "a2c15a593869499862ee28a81bdcbecfbd64036583b7550a4c8a465802a0e286",
    "evaluation_init_obs.npy": "2585f0366b9f39dadbd75949e7cf4e71c1c4f7f6f3eae556b297df8b24dae706",
}

DAYS = 50
FEE_LOW, FEE_HIGH = np.float32(1e-10), np.float32(1)
BUDGET = 100
MAX_COUPONS = 5.0
# Kept as computed upstream (0.30000000000000004 and 0.25 from 1 - 0.75), not as decimals.
PRICE_SPAN = 1.0 - 0.7
DEPTH_SCALE = 1 - 0.75
# Real value = normalised value * scale, per hidden-state index (spec section 3).
SCALE = [36.0, 4.0, 24.0, 4.0, 12.0, 400.0, 60.0, 1600.0, 50.0, 120.0, 45.0, 16.0, 12.0, 400.0,
         DEPTH_SCALE, 6.0, 5.0, DEPTH_SCALE]
# Indices clipped to [0, 1] after each day (0 and 5, the totals, are not).
CLIPPED = [i for i in range(18) if i not in (0, 5)]
# The rule constants are float32 values upstream (torch tensors): 0.4 is 0.4000000059604645.
P_QUARTER = float(np.float32(0.25))
P_SUNDAY = float(np.float32(0.4))
BONUS_WEIGHT = 10.0
# NeoRL-2's normalised score: 100 * (R - MIN) / (MAX - MIN) of the undiscounted return R.
SCORE_MIN, SCORE_MAX = 357.62, 602.21
HEADS = {"do": "do_action_model", "order": "disc_order_policy", "fee": "cont_order_policy"}


def normalised_score(episode_return):
    return 100.0 * (episode_return - SCORE_MIN) / (SCORE_MAX - SCORE_MIN)


class DataError(ValueError):
    """A shipped data file is missing or not the one the port was checked against."""


def _load(name):
    path = DATA / name
    if not path.is_file():
        raise DataError(f"salespromotion: {path} is missing (see {DATA / 'README.md'})")
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    if digest != CHECKSUMS[name]:
        raise DataError(f"salespromotion: {path} has sha256 {digest}, expected {CHECKSUMS[name]} "
                        f"(the file is corrupted or replaced; restore it from git)")
    return np.load(path)


_SHARED = {}


def shared():
    """Weights, initial states and the user order, loaded and checked once per process."""
    if not _SHARED:
        weights = _load("user_model.npz")
        _SHARED["model"] = UserModel({key: weights[key] for key in weights.files})
        _SHARED["states"] = _load("test_initial_states_10000_people.npy")
        _SHARED["observations"] = _load("evaluation_init_obs.npy")
        numbers = np.arange(10000)
        np.random.RandomState(42).shuffle(numbers)
        _SHARED["users"] = {"train": numbers[:5000], "val": numbers[5000:]}
    return _SHARED


class UserModel:
    """The five-member ensemble of spec section 5: per member three heads (do, order value, fee),
    each an MLP 256-128-64 with LeakyReLU(0.01), in float32.

    For speed the 15 head networks run as one stack: the first layer is one product of the whole
    18-value state with the 15 first layers side by side (each reads only its own inputs: zero
    weights elsewhere), then one batched product per layer, the output layers padded to 6 columns
    (do: 2 logits; order: 6 logits; fee: mean, log std). About 15 numpy calls a day."""

    INPUTS = {"do": slice(10, 18), "order": slice(1, 5), "fee": slice(6, 10)}
    WIDTH = 6

    def __init__(self, weights):
        def layer(m, head, name):
            return weights[f"models.{m}.{HEADS[head]}.{name}.weight"], weights[f"models.{m}.{HEADS[head]}.{name}.bias"]

        nets = [(m, head) for head in ("do", "order", "fee") for m in range(5)]
        body = {"do": "discrete_policy_model", "order": "discrete_policy_model", "fee": "gaussian_net_model"}
        first = np.zeros((18, 15 * 256), dtype=np.float32)
        first_bias = np.zeros((15, 1, 256), dtype=np.float32)
        hidden = [(np.zeros((15, 256, 128), np.float32), np.zeros((15, 1, 128), np.float32)),
                  (np.zeros((15, 128, 64), np.float32), np.zeros((15, 1, 64), np.float32))]
        out = np.zeros((15, 64, self.WIDTH), dtype=np.float32)
        out_bias = np.zeros((15, 1, self.WIDTH), dtype=np.float32)
        for i, (m, head) in enumerate(nets):
            w, b = layer(m, head, f"{body[head]}.0")
            first[self.INPUTS[head], i * 256:(i + 1) * 256] = w.T
            first_bias[i, 0] = b
            for depth, (hw, hb) in enumerate(hidden, start=1):
                w, b = layer(m, head, f"{body[head]}.{depth}")
                hw[i], hb[i, 0] = w.T, b
            if head == "fee":
                (wm, bm), (ws, bs) = layer(m, head, "mean_layer"), layer(m, head, "log_std_layer")
                w, b = np.concatenate([wm, ws]), np.concatenate([bm, bs])
            else:
                w, b = layer(m, head, "output_layer.0" if head == "do" else "output_layer")
            out[i, :, :len(b)], out_bias[i, 0, :len(b)] = w.T, b
            if head == "do":
                # Padding logits of -inf: one softmax over 6 columns serves both discrete heads,
                # with exp(-inf) = 0 adding nothing to the do head's sum.
                out_bias[i, 0, len(b):] = -np.inf
        self.first, self.first_bias, self.hidden = first, first_bias, hidden
        self.out, self.out_bias = out, out_bias
        self.slope = np.float32(0.01)

    @staticmethod
    def _softmax(logits):
        e = np.exp(logits - logits.max(axis=1, keepdims=True))
        return e / e.sum(axis=1, keepdims=True)

    def __call__(self, state):
        """Per member: P(do) [5, 2], P(order value) [5, 6], the fee's mean and std [5]."""
        x = np.asarray(state, dtype=np.float32)[None, :] @ self.first
        x = x.reshape(15, 1, 256) + self.first_bias
        # LeakyReLU as max(x, 0.01x): the same values as torch's x if x > 0 else 0.01x.
        x = np.maximum(x, x * self.slope)
        for w, b in self.hidden:
            x = np.matmul(x, w) + b
            x = np.maximum(x, x * self.slope)
        y = (np.matmul(x, self.out) + self.out_bias)[:, 0, :]
        discrete = self._softmax(y[0:10])
        mean = 1 / (1 + np.exp(-y[10:15, 0]))
        std = np.exp(np.minimum(np.maximum(y[10:15, 1], np.float32(-20)), np.float32(2)))
        return discrete[0:5, 0:2], discrete[5:10], mean, std


class SeededDraws:
    """Every random draw of an episode from one PCG64 stream (the port's fix 1)."""

    def __init__(self, seed):
        self.rng = np.random.Generator(np.random.PCG64(seed))

    def members(self, do, order, mean, std):
        """The day's member draws: every member's uniforms and normal, and the member pick, are
        taken from the stream (so its position never depends on the model's outputs); only the
        picked member's are decoded: (member, do, order value index, fee draw before the clamp).
        The order value is an inverse-CDF draw on the six probabilities (summed in f64)."""
        u = self.rng.random(11).tolist()
        z = self.rng.standard_normal(5)
        m = int(u[10] * 5)
        act = 1 if u[m] >= do[m, 0] else 0
        value, cumulative = 0, 0.0
        for p in order[m, :5].tolist():
            cumulative += p
            value += u[5 + m] >= cumulative
        return m, act, value, mean[m] + std[m] * np.float32(z[m])

    def bernoulli(self, p):
        return 1 if self.rng.random() < p else 0

    def normal(self):
        return float(self.rng.standard_normal())


class ReplayDraws:
    """The draws one recorded episode made, in order (spec section 6): per day the five members'
    (do, order value, fee draw), the member index, then the rule draws as they happen. Also keeps
    what the simulator asked for (day and probability of every Bernoulli), for the tests."""

    def __init__(self, recorded):
        self.do = np.asarray(recorded["do_sample"], dtype=np.int64)
        self.order = np.asarray(recorded["order_k"], dtype=np.int64)
        self.fee = np.asarray(recorded["fee_raw"], dtype=np.float32)
        self.member_index = np.asarray(recorded["member"], dtype=np.int64)
        self.bern = list(np.asarray(recorded["bern_out"]))
        self.randn = list(np.asarray(recorded["randn_value"]))
        self.day = 0
        self.asked_bernoulli = []
        self.asked_normal = []

    def members(self, do, order, mean, std):
        m = int(self.member_index[self.day])
        return m, int(self.do[self.day, m]), int(self.order[self.day, m]), self.fee[self.day, m]

    def bernoulli(self, p):
        self.asked_bernoulli.append((self.day, p))
        return int(self.bern.pop(0))

    def normal(self):
        self.asked_normal.append(self.day)
        return float(self.randn.pop(0))


def _episode_user(seed, users):
    """users[RandomState(seed).permutation(len)[0]]: upstream's pick for seeds below 2^32."""
    if seed < 2**32:
        state = np.random.RandomState(seed)
    else:
        state = np.random.RandomState([(seed >> shift) & 0xFFFFFFFF for shift in range(0, seed.bit_length(), 32)])
    return int(users[state.permutation(len(users))[0]])


def repeated_sum(value, count):
    """value added to itself `count` times, one addition at a time: the spec's reading of how
    upstream sums its list of identical coupon prices (spec section 4, steps 1 and 4)."""
    total = 0.0
    for _ in range(count):
        total += value
    return total


class Simulator:
    """One user's hidden state and the counters the observation keeps (spec sections 3, 4, 7)."""

    def __init__(self, model, state18, observation4, draws):
        self.model = model
        self.draws = draws
        self.s = [float(v) for v in state18]
        self.given = 0.0
        self.days = 60.0
        self.weekday = 1.0
        self.obs = [float(v) for v in observation4] + [0.0, 0.0, 0.0, 0.0]
        # A dict of lists (the replay test sets one) records each day's states and model outputs.
        self.trace = None

    def coupons(self, action):
        """Section 2: the action's coupon count (after the budget) and price factor."""
        # (a + 1) / 2 in the action's own precision (an f32 action stays f32 upstream); the rest
        # in f64. For f32 values, rounding the exact f64 sum a + 1 to f32 is the f32 sum.
        a0, a1 = (min(max(float(v), -1.0), 1.0) for v in action.reshape(2))
        u0, u1 = (a0 + 1) / 2, (a1 + 1) / 2
        if action.dtype == np.float32:
            u0, u1 = float(np.float32(u0)), float(np.float32(u1))
        x0, x1 = u0 * MAX_COUPONS + 0.0, u1 * PRICE_SPAN + 0.7
        count = float(min(max(round(x0), 0), 5))
        if self.given + count > BUDGET:
            count -= self.given + count - BUDGET
        self.given += count
        return count, x1

    def day(self, action):
        count, discount = self.coupons(action)
        price = min(max(discount, 0.75), 0.95)
        s = self.s
        k = int(count)
        s[16] = min(k, 5) / 5
        s[17] = (1 - repeated_sum(price, k) / k) / DEPTH_SCALE if k > 0 else 0.0
        h = [v * c for v, c in zip(s, SCALE)]
        if self.trace is not None:
            self.trace["state18_pre"].append(list(s))

        do, order, mean, std = self.model(s)
        member, act, value_index, fee_raw = self.draws.members(do, order, mean, std)
        # The picked member's output in float32, as upstream computes it for all five.
        fee_draw = min(max(np.float32(fee_raw), FEE_LOW), FEE_HIGH)
        orders_fraction = np.float32(act) * (np.float32(value_index + 1) / np.float32(6))
        fee_fraction = np.float32(act) * fee_draw
        n = float(round(float(orders_fraction * np.float32(6))))
        fee = float(fee_fraction * np.float32(100))
        if self.trace is not None:
            for key, v in (("do_probs", do), ("order_probs", order), ("fee_mean", mean), ("fee_std", std),
                           ("user_action_net", [orders_fraction, fee_fraction]), ("member", member)):
                self.trace[key].append(v)

        n, fee = self.rules(h, n, fee, k)
        used = min(n, k)
        if used > 0:
            mean_price, depth = repeated_sum(price, int(used)) / used, min(1.0, 1 - price)
        else:
            mean_price, depth = 0.95, 0.25
        react = n if (h[10] >= 1 and n >= 1 and used > 0) else 0.0
        cost = 1 * n + fee * n * 0.65
        gmv = fee * n - (1 - mean_price) * used * fee
        self.s = self.next_state(h, n, fee, depth)
        if self.trace is not None:
            self.trace["state18_post"].append(list(self.s))
        return self.observe(n, fee, cost, gmv, react)

    def rules(self, h, n, fee, coupons):
        """Section 4.3, R1 to R5, in order."""
        bern = self.draws.bernoulli
        weekday = h[15]
        if weekday == 0 or weekday == 4:
            n += bern(P_QUARTER)
        elif weekday == 5 and n >= 1:
            n -= bern(P_QUARTER)
        elif weekday == 6 and n >= 1:
            n -= bern(P_SUNDAY)
        held, depth, expectation = h[16], h[17], h[14]
        if held > 0 and n == 0 and depth < expectation:
            n += bern(depth)
        elif held > 0 and n == 0 and depth >= expectation:
            n = 1.0
        elif held > 0 and n >= 1 and depth < expectation:
            n -= bern(1 - depth)
        elif held == 0 and n >= 1:
            if expectation >= 0.15:
                n -= float(round(0.75 * n))
            else:
                n -= bern(P_QUARTER)
        if 0.25 <= depth < 0.35:
            n += bern(depth)
        elif depth >= 0.35:
            n += bern(1.5 * depth)
        if fee > 0:
            fee = min(max(fee, max(h[8] - np.sqrt(h[7]), 0)), max(h[9], h[6] + 3 * np.sqrt(h[9])))
        n = float(round(n))
        if n >= 1 and fee <= 0.1:
            fee = h[6] + float(np.float32(self.draws.normal()) * np.float32(1.5))
            if fee <= 0.1:
                n, fee = 0.0, 0.0
        elif n == 0:
            fee = 0.0
        return n, float(fee)

    @staticmethod
    def running(h, offset, x, present):
        """Section 4.5's five running statistics (total, mean, M2, min, max) of x."""
        total, mean, m2, low, high = h[offset:offset + 5]
        j = float(round(total / (mean + 1e-10) * (mean > 0)))
        mean_next = mean + (1 / (j + 1)) * (x - mean) * present
        m2_next = m2 + (x - mean_next) * (x - mean) * present
        low_next = (low == 0) * x + (x == 0) * low + (low > 0 and x > 0) * min(low, x)
        return [total + x, mean_next, m2_next, low_next, max(high, x)]

    def next_state(self, h, n, fee, depth):
        g, gf = float(n > 0), float(fee > 0)
        real = self.running(h, 0, n, g) + self.running(h, 5, fee, gf)
        real += [(n < 1) * (h[10] + 1), 0.99 * h[11] + n, 0.99 * h[12] + g, 0.99 * h[13] + n * fee,
                 depth if h[14] > depth else h[14], (h[15] + 1) % 7, 0.0, 0.0]
        s = [v / c for v, c in zip(real, SCALE)]
        for i in CLIPPED:
            s[i] = min(max(s[i], 0.0), 1.0)
        return s

    def observe(self, n, fee, cost, gmv, react):
        """Section 7: the observation's counters and the reward."""
        orders = float(round(min(max(n, 0), 6)))
        spend = min(max(fee, 0), 100)
        if spend <= 0:
            orders = 0.0
        if orders <= 0:
            spend = 0.0
        self.days += 1
        o = self.obs
        o[0] += orders
        o[1] += (1 / self.days) * (orders - o[1])
        o[2] += (1 / self.days) * (spend - o[2])
        self.weekday = (self.weekday + 1) % 7
        o[3] = self.weekday
        o[4], o[5], o[6], o[7] = cost, gmv, self.given, react
        return (gmv - cost) + BONUS_WEIGHT * react


class SalesPromotion(gym.Env):
    metadata = {"render_modes": []}

    def __init__(self, users="train", user=None, replay=None):
        if users not in ("train", "val"):
            raise ValueError(f"salespromotion: unknown users {users!r} (expected 'train' or 'val')")
        data = shared()
        self._fixed_user = None if user is None else self._check_user(user, len(data["states"]))
        self._model, self._states, self._observations = data["model"], data["states"], data["observations"]
        self._users = data["users"][users]
        self._replay = replay
        self._seeds = None
        self.simulator = None
        self.user = None
        high = np.array([200, 10, 100, 6, np.inf, np.inf, 100, 6], dtype=np.float32)
        self.observation_space = gym.spaces.Box(np.zeros(8, dtype=np.float32), high, dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)

    def reset(self, seed=None, options=None):
        if seed is not None:
            if not isinstance(seed, (int, np.integer)) or seed < 0:
                raise ValueError(f"salespromotion: reset seed {seed!r} must be an integer of at least 0")
            self._seeds = np.random.Generator(np.random.PCG64([int(seed), 0x5EED]))
            episode_seed = int(seed)
        else:
            if self._seeds is None:
                self._seeds = np.random.Generator(np.random.PCG64())
            episode_seed = int(self._seeds.integers(2**32))
        super().reset(seed=episode_seed)
        user = (options or {}).get("user", self._fixed_user)
        if user is None:
            user = _episode_user(episode_seed, self._users)
        self.user = self._check_user(user, len(self._states))
        draws = ReplayDraws(self._replay) if self._replay is not None else SeededDraws(episode_seed)
        self.simulator = Simulator(self._model, self._states[self.user], self._observations[self.user], draws)
        return self._observation(), {"user": self.user}

    @staticmethod
    def _check_user(user, count):
        if isinstance(user, bool) or not isinstance(user, (int, np.integer)) or not 0 <= user < count:
            raise ValueError(f"salespromotion: unknown user index {user!r} (expected an integer from 0 to {count - 1})")
        return int(user)

    def step(self, action):
        if self.simulator is None:
            raise RuntimeError("salespromotion: step before reset")
        action = np.asarray(action)
        if action.shape not in ((2,), (1, 2)) or action.dtype.kind != "f":
            raise ValueError(f"salespromotion: step: an action of shape {action.shape} and type {action.dtype}, "
                             f"expected 2 floats (coupons, discount) in [-1, 1]")
        if not (math.isfinite(action.flat[0]) and math.isfinite(action.flat[1])):
            raise ValueError(f"salespromotion: step: action {action.tolist()} is not finite")
        reward = self.simulator.day(action)
        if isinstance(self.simulator.draws, ReplayDraws):
            self.simulator.draws.day += 1
        o = self.simulator.obs
        return self._observation(), float(reward), False, False, {"bonus": BONUS_WEIGHT * o[7]}

    def _observation(self):
        return np.asarray(self.simulator.obs, dtype=np.float32)


def make(env_id, config):
    # Built directly, not through gymnasium's global registry: an id registered there keeps the
    # class of the first adapter that registered it, even when another copy of the adapter asks.
    config = dict(config)
    max_episode_steps = int(config.pop("max_episode_steps", DAYS))
    return gym.wrappers.TimeLimit(SalesPromotion(**config), max_episode_steps=max_episode_steps)


def describe():
    """What `shared()` loaded, for a quick look (`python adapter.py`)."""
    data = shared()
    return json.dumps({"users": {k: len(v) for k, v in data["users"].items()}, "states": list(data["states"].shape)})


if __name__ == "__main__":
    print(describe())
