"""The reference side of `exid bench learners`, run in the benchmark's own environment
(.bench-venv: the full torch 2.13.0, the libtorch exid links, and d3rlpy 2.8.1).

Three kinds of update step, each timed the way exid times its own (after warm-up steps, until
at least `min_seconds` have passed, one torch thread):

- "pytorch": exid's updates written in PyTorch from Python for this benchmark, operation for
  operation as exid computes them (double-DQN target, Huber TD, CQL(H), discrete BCQ, QR-DQN's
  fused quantile Huber loss, REM, ExID's regulariser on the mismatch set in exid's default form
  (the released code's: Q(s, a_t) keeps its gradient, factor 2), its coverage and teacher actions
  kept per dataset row; CRR's filtered cloning and
  expected TD target, R-BVE's SARSA and ranking terms, MCE's return regression, the last two on
  the behaviour columns exid writes; and, in continuous_reference.py, SAC, TD3+BC, SCQ, A2PR and
  CPED on continuous data, their Gaussian draws replayed from exid's streams for `check`),
  starting from the weights exid wrote, so `check` can compare their statistics step by step with exid's, and the ratio
  measures the implementations, not different algorithms;
- "authors": the structure of the ExID authors' CQL and ExID `learn` (sony/EXID, agent.py, class
  CQL), re-written here: a Python loop over the batch that tests the rule, runs the critic and the
  teacher on one state at a time and collects the mismatch set, then a second forward on it;
  no detach and the factor 2 (two MSE terms), an extra MSE of Q with itself when the teacher is off,
  four `.item()` reads per step;
- "d3rlpy": d3rlpy's DiscreteCQL and DiscreteBCQ `update` on the same data, with a 3×256 SELU
  encoder (d3rlpy has no SELU option, so a custom encoder factory).

A worker: one JSON command per stdin line, one JSON answer per stdout line.
"""

import copy
import dataclasses
import json
import os
import sys
import time
import warnings

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from continuous_reference import CONTINUOUS
from reference_nets import Data, Mlp, mlp_from

warnings.filterwarnings("ignore")
torch.set_num_threads(1)


# ---------------------------------------------------------------------------------------------
# Data and networks


def q_taken(q, actions):
    return q.gather(1, actions.unsqueeze(1)).squeeze(1)


def huber(prediction, target):
    return F.smooth_l1_loss(prediction, target, reduction="mean", beta=1.0)


def cartpole_coverage(states):
    """envs/classic/rules/cartpole-coverage.rules: both branches under theta_dot > 0.44 prescribe."""
    return states[:, 3] > 0.44


# ---------------------------------------------------------------------------------------------
# exid's updates in PyTorch ("pytorch")


class QCritic:
    def __init__(self, state, lr=1e-3, gamma=0.99, target_every=100, double=True, prefix="critic"):
        self.net = mlp_from(state, f"{prefix}.online.q")
        self.target = mlp_from(state, f"{prefix}.target.q")
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=lr)
        self.gamma, self.target_every, self.double, self.updates = gamma, target_every, double, 0

    def target_of(self, b):
        with torch.no_grad():
            next_target = self.target(b.next_observations)
            chosen = (self.net(b.next_observations) if self.double else next_target).argmax(1)
            return b.rewards + (1.0 - b.terminated) * q_taken(next_target, chosen) * self.gamma

    def step(self, loss):
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        self.updates += 1
        if self.updates % self.target_every == 0:
            self.target.load_state_dict(self.net.state_dict())


class Dqn:
    def __init__(self, state, **_):
        self.critic = QCritic(state)

    def update(self, b):
        q = self.critic.net(b.observations)
        q_data = q_taken(q, b.actions)
        td = huber(q_data, self.critic.target_of(b))
        self.critic.step(td)
        return {"td_loss": td.detach(), "q_mean": q_data.mean().detach()}


def conservative_penalty(q, actions):
    return (q.logsumexp(1) - q_taken(q, actions)).mean()


class Cql:
    def __init__(self, state, alpha=0.1, **_):
        self.critic, self.alpha = QCritic(state), alpha

    def terms(self, b):
        q = self.critic.net(b.observations)
        td = huber(q_taken(q, b.actions), self.critic.target_of(b))
        return q, td, conservative_penalty(q, b.actions)

    def stats(self, q, td, penalty, b):
        return {"td_loss": td.detach(), "cql_penalty": penalty.detach(), "q_mean": q_taken(q, b.actions).mean().detach()}

    def update(self, b):
        q, td, penalty = self.terms(b)
        self.critic.step(td + penalty * self.alpha)
        return self.stats(q, td, penalty, b)


class Exid(Cql):
    """In the warm start (the regulariser always applies), as exid's benchmark runs it. As exid,
    coverage and the teacher's action are computed once per dataset row (the teacher does not
    change in the warm start) and gathered per batch."""

    def __init__(self, state, data, lam=0.5, form="code", **_):
        super().__init__(state)
        self.teacher = mlp_from(state, "teacher.teacher")
        # exid's `form`s: "code" (its default, the released code's: Q(s, a_t) keeps its gradient,
        # factor 2) and "paper" (the rebuttal's stop-gradient, factor 1).
        self.lam, self.form = lam, form
        self.factor = {"code": 2.0, "paper": 1.0}[form]
        self.covered = cartpole_coverage(data.observations)
        with torch.no_grad():
            self.teacher_actions = self.teacher(data.observations).argmax(1)

    def update(self, b):
        q, td, penalty = self.terms(b)
        covered = self.covered.index_select(0, b.index)
        teacher_actions = self.teacher_actions.index_select(0, b.index)
        critic_actions = q.detach().argmax(1)
        mismatch = covered.logical_and(critic_actions.ne(teacher_actions)).float()
        count = mismatch.sum()
        q_critic = q_taken(q, critic_actions)
        q_teacher = q_taken(q, teacher_actions)
        if self.form == "paper":
            q_teacher = q_teacher.detach()
        regularizer = ((q_critic - q_teacher).square() * mismatch).sum() / count.clamp_min(1.0) * self.factor
        self.critic.step(td + penalty * self.alpha + regularizer * self.lam)
        stats = self.stats(q, td, penalty, b)
        stats.update(regularizer=regularizer.detach(), covered_share=covered.float().mean(), mismatch_share=mismatch.mean())
        return stats


class Bcq:
    def __init__(self, state, lr=3e-4, gamma=0.99, threshold=0.3, polyak=0.005, **_):
        self.q = mlp_from(state, "bcq.online.q")
        self.imitation = mlp_from(state, "bcq.online.imitation")
        self.target_q = mlp_from(state, "bcq.target.q")
        self.optimizer = torch.optim.Adam(list(self.q.parameters()) + list(self.imitation.parameters()), lr=lr)
        self.gamma, self.threshold, self.polyak = gamma, threshold, polyak

    def allowed_argmax(self, q, logits):
        probabilities = logits.softmax(1)
        allowed = (probabilities / probabilities.amax(1, keepdim=True)).gt(self.threshold)
        return q.where(allowed, torch.tensor(-1e8)).argmax(1)

    def update(self, b):
        with torch.no_grad():
            n = b.next_observations
            chosen = self.allowed_argmax(self.q(n), self.imitation(n))
            target = b.rewards + (1.0 - b.terminated) * q_taken(self.target_q(n), chosen) * self.gamma
        q_data = q_taken(self.q(b.observations), b.actions)
        logits = self.imitation(b.observations)
        td = huber(q_data, target)
        imitation = F.cross_entropy(logits, b.actions)
        loss = td + imitation + logits.square().mean() * 1e-2
        self.optimizer.zero_grad()
        loss.backward()
        self.optimizer.step()
        with torch.no_grad():
            for t, s in zip(self.target_q.parameters(), self.q.parameters()):
                t.mul_(1.0 - self.polyak).add_(s * self.polyak)
        return {"td_loss": td.detach(), "imitation_loss": imitation.detach(), "q_mean": q_data.mean().detach()}


class QrDqn:
    def __init__(self, state, actions, quantiles=50, kappa=1.0, **_):
        self.critic = QCritic(state, double=False)
        self.actions, self.n, self.kappa = actions, quantiles, kappa
        self.taus = (torch.arange(quantiles, dtype=torch.float32) * 2.0 + 1.0) / (2.0 * quantiles)

    def quantiles(self, net, states):
        return net(states).view(-1, self.actions, self.n)

    def of_actions(self, quantiles, actions):
        return quantiles.gather(1, actions.view(-1, 1, 1).expand(-1, 1, self.n)).squeeze(1)

    def update(self, b):
        with torch.no_grad():
            nxt = self.quantiles(self.critic.target, b.next_observations)
            best = nxt.mean(2).argmax(1)
            not_done = 1.0 - b.terminated
            target = b.rewards.unsqueeze(1) + not_done.unsqueeze(1) * self.of_actions(nxt, best) * self.critic.gamma
        current = self.of_actions(self.quantiles(self.critic.net, b.observations), b.actions)
        size = (current.shape[0], self.n, self.n)
        current_i = current.unsqueeze(2).expand(size)
        target_j = target.unsqueeze(1).expand(size)
        loss_huber = F.huber_loss(current_i, target_j, reduction="none", delta=self.kappa)
        taus = self.taus.view(1, self.n, 1)
        weight = (1.0 - taus).where(target_j.lt(current_i), taus)
        loss = (weight * loss_huber).sum() / (size[0] * self.n) / self.kappa
        self.critic.step(loss)
        return {"quantile_loss": loss.detach(), "q_mean": current.mean().detach()}


class Rem:
    def __init__(self, state, actions, heads=200, mixtures=None, **_):
        self.critic = QCritic(state, double=False)
        self.actions, self.heads_count = actions, heads
        self.mixtures = mixtures  # exid's draws (check), else torch's
        self.generator = torch.Generator().manual_seed(0)
        self.steps = 0

    def heads(self, net, states):
        return net(states).view(-1, self.heads_count, self.actions)

    def update(self, b):
        if self.mixtures is not None:
            weights = torch.from_numpy(self.mixtures[self.steps])
        else:
            weights = torch.rand(self.heads_count, generator=self.generator)
        self.steps += 1
        alpha = weights / weights.sum()
        mix = lambda h: (h * alpha.view(1, -1, 1)).sum(1)
        with torch.no_grad():
            nxt = mix(self.heads(self.critic.target, b.next_observations))
            target = b.rewards + (1.0 - b.terminated) * nxt.amax(1) * self.critic.gamma
        q_data = q_taken(mix(self.heads(self.critic.net, b.observations)), b.actions)
        loss = huber(q_data, target)
        self.critic.step(loss)
        return {"td_loss": loss.detach(), "q_mean": q_data.mean().detach()}


class Crr:
    """Discrete CRR as exid's algos/crr.rs: the policy's weighted cloning step (binary filter on
    the advantage against m = 4 actions sampled from π by inverse CDF), then the critic's TD step
    on the expectation of Q' under π' at s'; both targets copied on the critic's 100th steps."""

    def __init__(self, state, actions, samples=4, uniforms=None, **_):
        self.critic = QCritic(state, double=False)
        self.policy = mlp_from(state, "policy.online.policy")
        self.target_policy = mlp_from(state, "policy.target.policy")
        self.optimizer = torch.optim.Adam(self.policy.parameters(), lr=1e-3)
        self.actions, self.samples = actions, samples
        self.uniforms = uniforms  # exid's draws (check), else torch's
        self.generator = torch.Generator().manual_seed(0)
        self.steps = 0

    def update(self, b):
        rows = b.actions.shape[0]
        if self.uniforms is not None:
            uniforms = torch.from_numpy(self.uniforms[self.steps])
        else:
            uniforms = torch.rand((self.samples, rows), generator=self.generator)
        self.steps += 1
        logits = self.policy(b.observations)
        with torch.no_grad():
            q = self.critic.net(b.observations)
            cumulative = logits.softmax(1).cumsum(1).unsqueeze(0)
            sampled = (uniforms.unsqueeze(-1) >= cumulative).sum(-1).clamp_max(self.actions - 1)
            baseline = q.unsqueeze(0).expand(self.samples, -1, -1).gather(2, sampled.unsqueeze(-1)).squeeze(-1).mean(0)
            weights = (q_taken(q, b.actions) - baseline).gt(0.0).float()
        policy_loss = -(q_taken(logits.log_softmax(1), b.actions) * weights).mean()
        self.optimizer.zero_grad()
        policy_loss.backward()
        self.optimizer.step()
        with torch.no_grad():
            next_policy = self.target_policy(b.next_observations).softmax(1)
            value = (next_policy * self.critic.target(b.next_observations)).sum(1)
            target = b.rewards + (1.0 - b.terminated) * value * self.critic.gamma
        q = self.critic.net(b.observations)
        q_data = q_taken(q, b.actions)
        td = huber(q_data, target)
        self.critic.step(td)
        if self.critic.updates % self.critic.target_every == 0:
            self.target_policy.load_state_dict(self.policy.state_dict())
        return {"td_loss": td.detach(), "policy_loss": policy_loss.detach(), "filter_share": weights.mean(), "q_mean": q_data.mean().detach()}


class BehaviourColumns:
    """The behaviour's next action, whether it is known, and the return-to-go, per dataset row
    (exid computes them from the parent episodes and writes them for both sides)."""

    def __init__(self, path):
        arrays = np.load(path)
        self.next_action = torch.from_numpy(arrays["next_action"].astype(np.int64))
        self.has_next = torch.from_numpy(arrays["has_next"].astype(np.float32))
        self.return_to_go = torch.from_numpy(arrays["return_to_go"].astype(np.float32))


class Bve:
    """R-BVE as exid's algos/bve.rs: SARSA on the behaviour's next action from the target network,
    the Huber TD over the rows with a known target, plus α = 0.05 times the ranking penalty with
    margin ν = 0.05."""

    def __init__(self, state, columns, ranking=0.05, margin=0.05, **_):
        self.critic = QCritic(state, double=False)
        self.columns, self.ranking, self.margin = columns, ranking, margin

    def update(self, b):
        next_actions = self.columns.next_action.index_select(0, b.index)
        has_target = self.columns.has_next.index_select(0, b.index).maximum(b.terminated)
        with torch.no_grad():
            target = b.rewards + (1.0 - b.terminated) * q_taken(self.critic.target(b.next_observations), next_actions) * self.critic.gamma
        q = self.critic.net(b.observations)
        q_data = q_taken(q, b.actions)
        td = (F.smooth_l1_loss(q_data, target, reduction="none", beta=1.0) * has_target).sum() / has_target.sum().clamp_min(1.0)
        others = 1.0 - F.one_hot(b.actions, q.shape[1]).float()
        gaps = (q - q_data.unsqueeze(1) + self.margin).relu()
        ranking = (gaps.square() * others).sum(1).mean()
        self.critic.step(td + ranking * self.ranking)
        return {"td_loss": td.detach(), "ranking_penalty": ranking.detach(), "q_mean": q_data.mean().detach()}


class Mce:
    """MCE as exid's algos/mce.rs: Q(s, a) regressed by Huber on the behaviour's return-to-go."""

    def __init__(self, state, columns, **_):
        self.critic = QCritic(state, double=False, target_every=2**63)
        self.columns = columns

    def update(self, b):
        returns = self.columns.return_to_go.index_select(0, b.index)
        q = self.critic.net(b.observations)
        q_data = q_taken(q, b.actions)
        loss = huber(q_data, returns)
        self.critic.step(loss)
        return {"mc_loss": loss.detach(), "q_mean": q_data.mean().detach()}


PYTORCH = {"dqn": Dqn, "cql": Cql, "bcq": Bcq, "qr-dqn": QrDqn, "rem": Rem, "exid": Exid, "crr": Crr, "bve": Bve, "mce": Mce, **CONTINUOUS}


# ---------------------------------------------------------------------------------------------
# The authors' structure ("authors")


class AuthorsCql:
    """The shape of the authors' `CQL.learn` with `use_teach` off (or on: `AuthorsExid`)."""

    use_teacher = False

    def __init__(self, state, lr=1e-3, alpha=0.1, lam=0.5, **_):
        self.student_network = mlp_from(state, "critic.online.q")
        self.student_network_target = copy.deepcopy(self.student_network)
        self.optimizer = torch.optim.Adam(self.student_network.parameters(), lr=lr)
        self.huber = nn.SmoothL1Loss()
        self.alpha, self.lam, self.discount, self.iterations = alpha, lam, 0.99, 0

    def learn(self, b, episode=0):
        state, action = b.observations, b.actions.unsqueeze(1)
        reward, next_state, not_done = b.rewards.unsqueeze(1), b.next_observations, (1.0 - b.terminated).unsqueeze(1)
        self.student_network.train()
        self.student_network_target.train()
        with torch.no_grad():
            next_action = self.student_network(next_state).argmax(dim=1, keepdim=True)
            target_q = reward + not_done * self.discount * self.student_network_target(next_state).gather(1, next_action)
        current_qs = self.student_network(state)
        current_q = current_qs.gather(1, action)
        q_loss = self.huber(current_q, target_q)
        r_loss = torch.mean(self.alpha * (torch.logsumexp(current_qs, dim=1) - current_qs.gather(1, action).squeeze(1)))
        if self.use_teacher:
            rule_loss = self.teacher_loss(state, current_qs, episode)
        else:
            rule_loss = F.mse_loss(current_qs, current_qs)
        _ = rule_loss.detach().item()
        self.optimizer.zero_grad()
        loss = q_loss + r_loss + self.lam * rule_loss
        loss.backward()
        self.optimizer.step()
        self.iterations += 1
        if self.iterations % 100 == 0:
            self.student_network_target.load_state_dict(self.student_network.state_dict())
        return loss.detach().cpu().item(), r_loss.detach().cpu().item(), q_loss.detach().cpu().item(), rule_loss.detach().item()

    def update(self, b):
        self.learn(b)
        return {}


class AuthorsExid(AuthorsCql):
    use_teacher = True

    def __init__(self, state, **kwargs):
        super().__init__(state, **kwargs)
        self.teacher_actor = mlp_from(state, "teacher.teacher")
        self.warm_start = 30

    def critic_action(self, s):
        self.student_network.eval()
        with torch.no_grad():
            values = self.student_network(s.unsqueeze(0))
        self.student_network.train()
        return np.argmax(values.cpu().data.numpy(), axis=1)

    def teacher_action(self, s):
        obs = torch.Tensor(s)
        self.teacher_actor.eval()
        probs = self.teacher_actor(obs)
        self.teacher_actor.train()
        return np.argmax(probs.cpu().data.numpy())

    def teacher_loss(self, states, current_qs, episode):
        rule_actions, critic_actions, mismatched = [], [], []
        for s in copy.deepcopy(states):
            if bool(s[3] > 0.44):
                predicted = self.critic_action(s)
                ruled = self.teacher_action(s)
                if predicted != ruled:
                    mismatched.append(s.cpu().data.numpy())
                    rule_actions.append(ruled)
                    critic_actions.append(predicted[0])
        if not mismatched:
            return F.mse_loss(current_qs, current_qs)
        rule_actions = torch.from_numpy(np.vstack(rule_actions)).long()
        critic_actions = torch.from_numpy(np.vstack(critic_actions)).long()
        mismatched = torch.from_numpy(np.vstack(mismatched)).float()
        q = self.student_network(mismatched)
        q_pred, q_rule = q.gather(1, critic_actions), q.gather(1, rule_actions)
        # In the warm start (episode < warm_start) the regulariser always applies.
        return F.mse_loss(q_pred, q_rule) + F.mse_loss(q_rule, q_pred)


AUTHORS = {"cql": AuthorsCql, "exid": AuthorsExid}


# ---------------------------------------------------------------------------------------------
# d3rlpy


def d3rlpy_learner(algo, batch, data, seed):
    import d3rlpy
    from d3rlpy.models.encoders import Encoder, EncoderFactory

    class SeluEncoder(Encoder):
        def __init__(self, inputs):
            super().__init__()
            self.mlp = Mlp(inputs, [256, 256], 256)

        def forward(self, x):
            return F.selu(self.mlp(x))

    @dataclasses.dataclass()
    class SeluEncoderFactory(EncoderFactory):
        def create(self, observation_shape):
            return SeluEncoder(observation_shape[0])

        @staticmethod
        def get_type():
            return "exid-selu"

    d3rlpy.seed(seed)
    a = data.arrays
    observations, next_observations = a["observations"], a["next_observations"]
    # Reduced data is a subset of rows: an episode ends wherever the next row does not continue it.
    continues = np.zeros(len(observations), dtype=bool)
    continues[:-1] = np.all(next_observations[:-1] == observations[1:], axis=1)
    terminals = a["terminated"].astype(np.float32)
    timeouts = (~continues & (terminals == 0)).astype(np.float32)
    dataset = d3rlpy.dataset.MDPDataset(
        observations=observations, actions=a["actions"].astype(np.int64), rewards=a["rewards"].astype(np.float32),
        terminals=terminals, timeouts=timeouts, action_space=d3rlpy.ActionSpace.DISCRETE,
    )
    common = dict(batch_size=batch, gamma=0.99, target_update_interval=100, encoder_factory=SeluEncoderFactory())
    if algo == "cql":
        config = d3rlpy.algos.DiscreteCQLConfig(learning_rate=1e-3, alpha=0.1, **common)
    elif algo == "bcq":
        config = d3rlpy.algos.DiscreteBCQConfig(learning_rate=3e-4, action_flexibility=0.3, **common)
    else:
        raise ValueError(f"d3rlpy side has cql and bcq, not {algo}")
    learner = config.create(device="cpu:0")
    learner.build_with_dataset(dataset)
    # Batches drawn beforehand and cycled: d3rlpy samples a batch one transition at a time in
    # Python, and only its update is timed.
    pool = [dataset.sample_transition_batch(batch) for _ in range(64)]
    state = {"i": 0}

    def step():
        learner.update(pool[state["i"] % len(pool)])
        state["i"] += 1

    return step


# ---------------------------------------------------------------------------------------------
# Timing and checking


def timed(step, min_seconds, warmup):
    for _ in range(warmup):
        step()
    steps, started = 0, time.perf_counter()
    while True:
        step()
        steps += 1
        elapsed = time.perf_counter() - started
        if steps >= 20 and elapsed >= min_seconds:
            return {"updates_per_second": steps / elapsed, "steps": steps, "seconds": elapsed}


def build(kind, algo, state, actions, data, extra):
    table = {"pytorch": PYTORCH, "authors": AUTHORS}[kind]
    if algo not in table:
        raise ValueError(f"the {kind} side has no {algo}")
    return table[algo](state, actions=actions, data=data, **extra)


def data_of(command, data, cache):
    """The command's own (continuous) data, loaded once, or the worker's discrete data."""
    path = command.get("data")
    if not path:
        return data
    if ("data", path) not in cache:
        cache[("data", path)] = Data(path, action_type=np.float32)
    return cache[("data", path)]


def columns_of(command):
    path = command.get("columns")
    return {"columns": BehaviourColumns(path)} if path and os.path.exists(path) else {}


def handle(command, data, cache):
    op = command["op"]
    if op == "versions":
        try:
            import d3rlpy

            d3rlpy_version = d3rlpy.__version__
        except ImportError:  # only its two learners need it
            d3rlpy_version = None
        return {"python": sys.version.split()[0], "torch": torch.__version__, "d3rlpy": d3rlpy_version, "numpy": np.__version__}
    if op == "time":
        kind, algo, batch = command["impl"], command["algo"], command["batch"]
        if kind == "d3rlpy":
            key = (algo, batch)
            if key not in cache:
                cache[key] = d3rlpy_learner(algo, batch, data, command["seed"])
            step = cache[key]
        else:
            state = dict(np.load(command["state"]))
            on = data_of(command, data, cache)
            extra = columns_of(command)
            if algo in CONTINUOUS:
                extra["seed"] = command["seed"]
            learner = build(kind, algo, state, command["actions"], on, extra)
            generator = torch.Generator().manual_seed(command["seed"])
            step = lambda: learner.update(on.sample(generator, batch))
        return timed(step, command["min_seconds"], command["warmup"])
    if op == "check":
        state = dict(np.load(command["state"]))
        check = np.load(command["check"])
        extra = columns_of(command)
        for name in ("mixtures", "uniforms"):
            if name in check:
                extra[name] = check[name]
        if command["algo"] in CONTINUOUS:
            extra["noise"] = {name: check[name] for name in check.files if name.startswith("noise.")}
        on = data_of(command, data, cache)
        learner = build("pytorch", command["algo"], state, command["actions"], on, extra)
        rows = []
        for index in check["indices"]:
            stats = learner.update(on.rows(torch.from_numpy(index.astype(np.int64))))
            rows.append({k: float(v) for k, v in stats.items()})
        return {"stats": rows}
    raise ValueError(f"unknown op {op}")


def main():
    # Answers go to the original stdout; everything else that prints (d3rlpy logs to stdout) goes
    # to stderr.
    answers = os.fdopen(os.dup(1), "w")
    os.dup2(2, 1)
    sys.stdout = sys.stderr
    data = Data(sys.argv[1])
    cache = {}
    for line in sys.stdin:
        if not line.strip():
            continue
        try:
            answer = handle(json.loads(line), data, cache)
        except Exception as error:  # the answer carries it; exid prints it with the command
            answer = {"error": f"{type(error).__name__}: {error}"}
        print(json.dumps(answer), file=answers, flush=True)


if __name__ == "__main__":
    main()
