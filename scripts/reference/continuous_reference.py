"""exid's continuous learners written in PyTorch from Python for `exid bench learners`: SAC,
CQL-SAC, TD3+BC, SCQ, A2PR and CPED, operation for operation as harness/src/algos/{sac,cql_sac,
td3bc,scq,a2pr,cped,action_vae}.rs compute them, from the weights exid wrote. Imported by learners_reference.py.

Actions are in [-1, 1]^d inside a learner and states standardised, as exid's `sac::Space` does.
Every Gaussian draw comes from a `Noise`: exid's own draws replayed in order (the agreement check)
or torch's generator (timing).
"""

import math

import numpy as np
import torch
import torch.nn.functional as F

from reference_nets import mlp_from


class Noise:
    """One random stream: exid's draws replayed in order, or torch's generator."""

    def __init__(self, replay=None, generator=None):
        self.replay, self.at, self.generator = replay, 0, generator

    def take(self, shape):
        count = math.prod(shape)
        if self.at + count > len(self.replay):
            raise ValueError(f"the replayed noise ran out after {self.at} draws")
        values = self.replay[self.at : self.at + count]
        self.at += count
        return values

    def normal(self, shape, std=1.0):
        """Standard normal draws times `std`, in f32 (exid's: f64 draws scaled, then cast)."""
        if self.replay is None:
            return torch.randn(shape, generator=self.generator) * std
        return torch.from_numpy((self.take(shape) * std).astype(np.float32)).view(shape)

    def uniform(self, shape):
        """Uniform f32 draws in [0, 1)."""
        if self.replay is None:
            return torch.rand(shape, generator=self.generator)
        return torch.from_numpy(self.take(shape).astype(np.float32)).view(shape)


def noise_streams(names, noise, seed):
    """One Noise per stream name: replayed where the check gave exid's draws, else torch's."""
    streams = {}
    for offset, name in enumerate(names):
        if noise is not None:
            streams[name] = Noise(replay=noise[f"noise.{name}"])
        else:
            streams[name] = Noise(generator=torch.Generator().manual_seed(seed * 7919 + offset))
    return streams


def relu_mlp(state, prefix):
    return mlp_from(state, prefix, activation=F.relu)


class Space:
    def __init__(self, state):
        tensor = lambda name: torch.from_numpy(state[f"space.{name}"].astype(np.float32))
        self.low, self.high, self.mean = tensor("low"), tensor("high"), tensor("mean")
        std = tensor("std")
        self.std = torch.where(std > 1e-6, std, torch.ones_like(std))

    def inputs(self, b):
        unit = ((b.actions - self.low) / (self.high - self.low) * 2.0 - 1.0).clamp(-0.999999, 0.999999)
        return (b.observations - self.mean) / self.std, (b.next_observations - self.mean) / self.std, unit


def adam(*networks, lr):
    return torch.optim.Adam([p for net in networks for p in net.parameters()], lr=lr)


def backward_step(optimizer, loss):
    # As exid's Adam: each optimizer zeroes its own gradients before its backward.
    optimizer.zero_grad()
    loss.backward()
    optimizer.step()


def soft_update(target, source, tau):
    with torch.no_grad():
        for t, s in zip(target.parameters(), source.parameters()):
            t.mul_(1.0 - tau).add_(s * tau)


class TwinCritic:
    def __init__(self, state, lr, tau):
        self.q1, self.q2 = relu_mlp(state, "critic.online.q1"), relu_mlp(state, "critic.online.q2")
        self.t1, self.t2 = relu_mlp(state, "critic.target.q1"), relu_mlp(state, "critic.target.q2")
        self.optimizer = adam(self.q1, self.q2, lr=lr)
        self.tau = tau

    def q(self, states, actions):
        x = torch.cat([states, actions], 1)
        return self.q1(x).squeeze(1), self.q2(x).squeeze(1)

    def target_min(self, states, actions):
        x = torch.cat([states, actions], 1)
        return self.t1(x).minimum(self.t2(x)).squeeze(1)

    def update_targets(self):
        soft_update(self.t1, self.q1, self.tau)
        soft_update(self.t2, self.q2, self.tau)


def twin_td_loss(q1, q2, target):
    return (q1 - target).square().mean() + (q2 - target).square().mean()


def squashed_log_prob(noise, log_std, action):
    gaussian = (noise.square() * -0.5 - log_std - 0.5 * math.log(2.0 * math.pi)).sum(1)
    squash = (-action.square() + (1.0 + 1e-6)).log().sum(1)
    return gaussian - squash


# ---------------------------------------------------------------------------------------------
# SAC (sac.rs)


class Sac:
    def __init__(self, state, actions, noise=None, seed=0, gamma=0.99, tau=5e-3, actor_lr=3e-4, critic_lr=3e-4, alpha_lr=3e-4, **_):
        self.space = Space(state)
        self.dims = actions
        self.actor = relu_mlp(state, "actor.actor")
        self.actor_optimizer = adam(self.actor, lr=actor_lr)
        self.critic = TwinCritic(state, critic_lr, tau)
        self.log_alpha = torch.tensor(state["temperature.log_alpha"].astype(np.float32)).requires_grad_(True)
        self.alpha_optimizer = torch.optim.Adam([self.log_alpha], lr=alpha_lr)
        self.target_entropy = -float(actions)
        self.gamma = gamma
        self.streams = noise_streams(self.stream_names(), noise, seed)
        self.noise = self.streams["policy_noise"]

    def stream_names(self):
        return ["policy_noise"]

    def alpha(self):
        return self.log_alpha.exp().detach()

    def sample(self, states):
        out = self.actor(states)
        mean, log_std = out[:, : self.dims], out[:, self.dims :].clamp(-5.0, 2.0)
        noise = self.noise.normal(tuple(mean.shape))
        action = (mean + log_std.exp() * noise).tanh()
        return action, squashed_log_prob(noise, log_std, action)

    def temperature_step(self, log_prob):
        loss = -(self.log_alpha * (log_prob.detach() + self.target_entropy)).mean()
        backward_step(self.alpha_optimizer, loss)

    def critic_terms(self, b):
        states, next_states, actions = self.space.inputs(b)
        with torch.no_grad():
            next_actions, next_log_prob = self.sample(next_states)
            soft = self.critic.target_min(next_states, next_actions) - self.alpha() * next_log_prob
            target = b.rewards + (1.0 - b.terminated) * soft * self.gamma
        q1, q2 = self.critic.q(states, actions)
        return states, next_states, q1, q2, twin_td_loss(q1, q2, target)

    def actor_step(self, states):
        actions, log_prob = self.sample(states)
        p1, p2 = self.critic.q(states, actions)
        actor_loss = (self.alpha() * log_prob - p1.minimum(p2)).mean()
        backward_step(self.actor_optimizer, actor_loss)
        self.temperature_step(log_prob)
        return actor_loss, log_prob

    def stats(self, q1, td, actor_loss, log_prob):
        return {"td_loss": td.detach(), "actor_loss": actor_loss.detach(), "q_mean": q1.mean().detach(), "alpha": self.alpha().squeeze(), "log_prob": log_prob.mean().detach()}

    def update(self, b):
        states, _, q1, _, td = self.critic_terms(b)
        backward_step(self.critic.optimizer, td)
        self.critic.update_targets()
        return self.stats(q1, td, *self.actor_step(states))


class CqlSac(Sac):
    """cql_sac.rs: SAC whose critic loss adds α_cql·(P_1 + P_2) over N proposals per state from
    each of uniform, π(·|s) and π(·|s′), importance-weighted."""

    def __init__(self, state, actions, noise=None, seed=0, actor_lr=3e-5, cql_alpha=5.0, cql_samples=10, **_):
        super().__init__(state, actions, noise, seed, actor_lr=actor_lr)
        self.proposals = self.streams["proposals"]
        self.cql_alpha, self.samples = cql_alpha, cql_samples

    def stream_names(self):
        return ["policy_noise", "proposals"]

    def penalty(self, states, next_states, q1, q2):
        b, n, d = states.shape[0], self.samples, self.dims
        repeat = lambda x: x.unsqueeze(1).expand(b, n, x.shape[1]).reshape(b * n, x.shape[1])
        here_states, next_repeated = repeat(states), repeat(next_states)
        uniform = self.proposals.uniform((b * n, d)) * 2.0 - 1.0
        uniform_density = d * math.log(0.5)
        with torch.no_grad():
            here, here_log = self.sample(here_states)
            there, there_log = self.sample(next_repeated)
        u1, u2 = self.critic.q(here_states, uniform)
        h1, h2 = self.critic.q(here_states, here)
        t1, t2 = self.critic.q(here_states, there)

        def per_critic(u, h, t, data):
            weighted = torch.cat([(u - uniform_density).view(b, n), (h - here_log).view(b, n), (t - there_log).view(b, n)], 1)
            return (weighted.logsumexp(1) - data).mean()

        return per_critic(u1, h1, t1, q1) + per_critic(u2, h2, t2, q2)

    def update(self, b):
        states, next_states, q1, q2, td = self.critic_terms(b)
        penalty = self.penalty(states, next_states, q1, q2)
        backward_step(self.critic.optimizer, td + penalty * self.cql_alpha)
        self.critic.update_targets()
        stats = self.stats(q1, td, *self.actor_step(states))
        stats["cql_penalty"] = penalty.detach()
        return stats


# ---------------------------------------------------------------------------------------------
# TD3 and TD3+BC (td3bc.rs)


class Td3:
    def __init__(self, state, actions, noise=None, seed=0, gamma=0.99, tau=5e-3, actor_lr=3e-4, critic_lr=3e-4, policy_noise=0.2, noise_clip=0.5, policy_delay=2, extra_streams=(), **_):
        self.space = Space(state)
        self.actor = relu_mlp(state, "actor.actor")
        self.target_actor = relu_mlp(state, "actor.target.actor")
        self.actor_optimizer = adam(self.actor, lr=actor_lr)
        self.critic = TwinCritic(state, critic_lr, tau)
        self.gamma, self.tau, self.sigma, self.clip, self.delay = gamma, tau, policy_noise, noise_clip, policy_delay
        self.streams = noise_streams(["target_noise", *extra_streams], noise, seed)
        self.updates = 0

    def smoothed_next_actions(self, next_states):
        with torch.no_grad():
            policy = self.target_actor(next_states).tanh()
            smoothing = self.streams["target_noise"].normal(tuple(policy.shape), self.sigma).clamp(-self.clip, self.clip)
            return (policy + smoothing).clamp(-1.0, 1.0)

    def target(self, b, next_states, next_actions):
        with torch.no_grad():
            return b.rewards + (1.0 - b.terminated) * self.critic.target_min(next_states, next_actions) * self.gamma

    def critic_step(self, loss):
        backward_step(self.critic.optimizer, loss)
        self.updates += 1

    def actor_due(self):
        return self.updates % max(self.delay, 1) == 0

    def policy(self, states):
        return self.actor(states).tanh()

    def update_targets(self):
        self.critic.update_targets()
        soft_update(self.target_actor, self.actor, self.tau)


def q_weight(q, alpha):
    return alpha / max(float(q.abs().mean().detach()), 1e-6)


class Td3Bc:
    def __init__(self, state, actions, noise=None, seed=0, alpha=2.5, **_):
        self.td3 = Td3(state, actions, noise, seed)
        self.alpha = alpha

    def update(self, b):
        td3 = self.td3
        states, next_states, actions = td3.space.inputs(b)
        next_actions = td3.smoothed_next_actions(next_states)
        target = td3.target(b, next_states, next_actions)
        q1, q2 = td3.critic.q(states, actions)
        td = twin_td_loss(q1, q2, target)
        td3.critic_step(td)
        stats = {"td_loss": td.detach(), "q_mean": q1.mean().detach()}
        if td3.actor_due():
            policy = td3.policy(states)
            q = td3.critic.q(states, policy)[0]
            bc = (policy - actions).square().mean()
            loss = -q.mean() * q_weight(q, self.alpha) + bc
            backward_step(td3.actor_optimizer, loss)
            td3.update_targets()
            stats.update(actor_loss=loss.detach(), bc_loss=bc.detach())
        return stats


# ---------------------------------------------------------------------------------------------
# The action VAE (action_vae.rs), SCQ (scq.rs) and A2PR (a2pr.rs)


class ActionVae:
    def __init__(self, state, lr):
        self.encoder, self.decoder = relu_mlp(state, "vae.encoder"), relu_mlp(state, "vae.decoder")
        self.latent = self.encoder.output.out_features // 2
        self.optimizer = adam(self.encoder, self.decoder, lr=lr)

    def reconstruct(self, states, actions, noise):
        out = self.encoder(torch.cat([states, actions], 1))
        mean, log_std = out[:, : self.latent], out[:, self.latent :].clamp(-4.0, 15.0)
        z = mean + log_std.exp() * noise.normal(tuple(mean.shape))
        return self.decoder(torch.cat([states, z], 1)).tanh(), mean, log_std

    def reconstruction_distance(self, states, actions, noise):
        return (self.reconstruct(states, actions, noise)[0] - actions).square().sum(1).sqrt()


def kl_to_standard_normal(mean, log_std):
    return ((log_std * 2.0).exp() + mean.square() - 1.0) * 0.5 - log_std


class Scq(Sac):
    def __init__(self, state, actions, noise=None, seed=0, vae_lr=1e-3, ood_penalty=1.0, **_):
        super().__init__(state, actions, noise, seed)
        self.vae = ActionVae(state, vae_lr)
        self.latent_noise = self.streams["vae_latent"]
        self.weight = ood_penalty

    def stream_names(self):
        return ["policy_noise", "vae_latent"]

    def update(self, b):
        states, next_states, actions = self.space.inputs(b)
        reconstruction, mean, log_std = self.vae.reconstruct(states, actions, self.latent_noise)
        kl = kl_to_standard_normal(mean, log_std).sum(1).mean()
        vae_loss = (reconstruction - actions).square().sum(1).mean() + kl
        backward_step(self.vae.optimizer, vae_loss)
        with torch.no_grad():
            threshold = self.vae.reconstruction_distance(states, actions, self.latent_noise).mean()
            next_actions, _ = self.sample(next_states)
            here_actions, _ = self.sample(states)
            both_states = torch.cat([states, next_states], 0)
            both_actions = torch.cat([here_actions, next_actions], 0)
            ood = self.vae.reconstruction_distance(both_states, both_actions, self.latent_noise).gt(threshold).float()
            target = b.rewards + (1.0 - b.terminated) * self.critic.target_min(next_states, next_actions) * self.gamma
        q1, q2 = self.critic.q(states, actions)
        td = twin_td_loss(q1, q2, target)
        o1, o2 = self.critic.q(both_states, both_actions)
        penalty = ((ood * o1).mean() + (ood * o2).mean()) * self.weight
        backward_step(self.critic.optimizer, td + penalty)
        sampled, log_prob = self.sample(states)
        self.temperature_step(log_prob)
        p1, p2 = self.critic.q(states, sampled)
        actor_loss = (self.alpha() * log_prob - p1.minimum(p2)).mean()
        backward_step(self.actor_optimizer, actor_loss)
        self.critic.update_targets()
        return {
            "td_loss": td.detach(), "actor_loss": actor_loss.detach(), "q_mean": q1.mean().detach(), "alpha": self.alpha().squeeze(),
            "log_prob": log_prob.mean().detach(), "ood_penalty": penalty.detach(), "ood_share": ood.mean(), "vae_loss": vae_loss.detach(),
        }


class A2pr:
    def __init__(self, state, actions, noise=None, seed=0, value_lr=3e-4, vae_lr=1e-3, alpha=2.5, mask=1.0, vae_weight=1.0, **_):
        self.td3 = Td3(state, actions, noise, seed, extra_streams=["vae_latent"])
        self.value = relu_mlp(state, "value.value")
        self.value_optimizer = adam(self.value, lr=value_lr)
        self.vae = ActionVae(state, vae_lr)
        self.latent_noise = self.td3.streams["vae_latent"]
        self.alpha, self.mask, self.vae_weight = alpha, mask, vae_weight

    def update(self, b):
        td3 = self.td3
        states, next_states, actions = td3.space.inputs(b)
        continues = (1.0 - b.terminated) * td3.gamma
        next_actions = td3.smoothed_next_actions(next_states)
        with torch.no_grad():
            target = b.rewards + continues * td3.critic.target_min(next_states, next_actions)
        q1, q2 = td3.critic.q(states, actions)
        td = twin_td_loss(q1, q2, target)
        td3.critic_step(td)

        with torch.no_grad():
            n1, n2 = td3.critic.q(next_states, next_actions)
            value_goal = target.minimum(b.rewards + continues * n1.minimum(n2))
        value = self.value(states).squeeze(1)
        value_loss = (value - value_goal).square().mean()
        backward_step(self.value_optimizer, value_loss)
        value = value.detach()

        with torch.no_grad():
            q_data = td3.critic.q(states, actions)[0]
        reconstruction, mean, log_std = self.vae.reconstruct(states, actions, self.latent_noise)
        positive = q_data.gt(value).float()
        recon = (positive.unsqueeze(1) * (reconstruction - actions).square()).mean() * self.vae_weight
        kl = kl_to_standard_normal(mean, log_std).mean()
        vae_loss = recon + kl * 0.5
        backward_step(self.vae.optimizer, vae_loss)

        stats = {"td_loss": td.detach(), "q_mean": q1.mean().detach(), "value_loss": value_loss.detach(), "vae_loss": vae_loss.detach(), "vae_kl": kl.detach()}
        if td3.actor_due():
            policy = td3.policy(states)
            q = td3.critic.q(states, policy)[0]
            with torch.no_grad():
                generated = self.vae.reconstruct(states, policy, self.latent_noise)[0]
                q_generated = td3.critic.q(states, generated)[0]
                take_generated = q_generated.ge(q_data)
                guided = torch.where(take_generated.unsqueeze(1), generated, actions)
                weight = (q_generated.ge(value).float() + q_data.gt(value).float()) * self.mask
            bc = (weight.unsqueeze(1) * (policy - guided).square()).mean()
            loss = -q.mean() * q_weight(q, self.alpha) + bc
            backward_step(td3.actor_optimizer, loss)
            td3.update_targets()
            stats.update(actor_loss=loss.detach(), bc_loss=bc.detach(), generated_fraction=take_generated.float().mean())
        return stats


# ---------------------------------------------------------------------------------------------
# CPED (cped.rs)


class Flow:
    def __init__(self, state, lr):
        self.layers = []
        while f"flow.coupling{len(self.layers)}.output.weight" in state:
            net = relu_mlp(state, f"flow.coupling{len(self.layers)}")
            features = net.output.out_features // 2
            mask = torch.tensor([float((i + len(self.layers)) % 2) for i in range(features)]).view(1, features)
            self.layers.append((mask, net))
        self.features = features
        self.optimizer = adam(*[net for _, net in self.layers], lr=lr)

    def log_density(self, states, actions):
        x = torch.cat([states, actions], 1)
        log_det = torch.zeros(x.shape[0])
        for mask, net in self.layers:
            out = net(x * mask)
            free = 1.0 - mask
            log_scale = out[:, : self.features].tanh() * free
            shift = out[:, self.features :] * free
            x = x * mask + (1.0 - mask) * (x * log_scale.exp() + shift)
            log_det = log_det + log_scale.sum(1)
        return x.square().sum(1) * -0.5 - 0.5 * self.features * math.log(2.0 * math.pi) + log_det


class Cped:
    def __init__(self, state, actions, noise=None, seed=0, flow_lr=1e-4, density_weight=50.0, **_):
        self.td3 = Td3(state, actions, noise, seed, actor_lr=1e-4)
        self.flow = Flow(state, flow_lr)
        self.weight = density_weight

    def update(self, b):
        td3 = self.td3
        states, next_states, actions = td3.space.inputs(b)
        flow_loss = -self.flow.log_density(states, actions).mean()
        backward_step(self.flow.optimizer, flow_loss)
        threshold = float(flow_loss.detach())

        next_actions = td3.smoothed_next_actions(next_states)
        target = td3.target(b, next_states, next_actions)
        q1, q2 = td3.critic.q(states, actions)
        td = twin_td_loss(q1, q2, target)
        td3.critic_step(td)
        stats = {"td_loss": td.detach(), "q_mean": q1.mean().detach(), "flow_nll": flow_loss.detach()}
        if td3.actor_due():
            policy = td3.policy(states)
            p1, p2 = td3.critic.q(states, policy)
            gap = (-self.flow.log_density(states, policy)).mean() - threshold
            loss = -p1.minimum(p2).mean() + gap * self.weight
            backward_step(td3.actor_optimizer, loss)
            td3.update_targets()
            stats.update(actor_loss=loss.detach(), density_gap=gap.detach())
        return stats


CONTINUOUS = {"sac": Sac, "cql-sac": CqlSac, "td3-bc": Td3Bc, "scq": Scq, "a2pr": A2pr, "cped": Cped}
