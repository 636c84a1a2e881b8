r"""Warm start of the PPO actor from a non-learned expert: behaviour cloning, then DAgger.

**(choice, off by default)** PPO alone learns the paper's mission slowly on 2 cores (README, "Policy
training"). With ``train_policy.imitation_missions > 0`` the actor of the SB3 model is first fitted to
the actions of an expert (``imitation_expert``), then PPO trains it as usual. Experts:

* ``greedy`` -- :class:`ckmtool.planners.GreedyPolicy`, a function of the observation alone (hover
  while an associated user is receiving, else fly at the nearest waiting one; with link feedback it
  delivers on the move), so the actor can copy it;
* ``planner`` -- :class:`ckmtool.planners.OraclePlanner`, its hover points come from the
  true channel, which the actor never observes: measured, the cloned actor then falls into
  oscillations it cannot get out of (README, "Policy training").

1. **Behaviour cloning** (Pomerleau 1991): the expert flies ``imitation_missions`` training layouts;
   every (observation, expert action) pair of a flying mission is kept.
2. **DAgger** (Ross, Gordon, Bagnell 2011), ``dagger_rounds`` times: the *actor* flies
   ``dagger_missions`` new layouts (deterministic actions) while the expert, stepped on the same
   observations, labels each visited state with the action it would take there. The pairs join the
   data set and the actor is fitted again on all of it. This corrects the drift of pure cloning: the
   actor learns what to do in the states its own mistakes lead to.

The fit minimises, over the actor's mean action ``mu = action_net(pi_net(obs))``,
``(mu_a - a_a)^2 + (2 / pi^2) (1 - cos(pi (mu_theta - a_theta))) + (mu_phi - a_phi)^2 + (mu_P - a_P)^2``:
squared error, except for the heading, whose action ``theta / pi - 1`` wraps (-1 and +1 are both
+x), so its error is measured on the circle (the factor makes it ``(mu_theta - a_theta)^2`` for small
errors). The log standard deviation is not fitted; PPO keeps ``log_std_init``.

The expert acts on the env's raw observation; the actor sees it after the policy's observation
transform (``user_order``). Training layouts come from ``ckmtool.evaluation.make_layouts`` with the
training seed, never the evaluation's ``layout_seed``. With ``link_feedback`` the observations
carry the link feedback (:class:`~ckmtool.env.spaces.ObsLayout`); the greedy expert then delivers on
the move, and ``transform`` must be built for that layout
(``observation_transform(user_order, feedback=True)``, as :func:`ckmtool.policy.train_ppo` does).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from ckmtool.env.spaces import ActionCodec
from ckmtool.errors import UserError
from ckmtool.evaluation import make_layouts, rollout


@dataclass
class Demonstrations:
    """Observations (as the actor sees them) ``[m, D]`` and expert actions ``[m, 4]``."""

    obs: np.ndarray
    actions: np.ndarray

    def __len__(self) -> int:
        return len(self.obs)

    def extend(self, other: Demonstrations) -> Demonstrations:
        return Demonstrations(
            np.concatenate([self.obs, other.obs]), np.concatenate([self.actions, other.actions])
        )


EXPERTS = ("greedy", "planner")


def make_expert(name: str):
    """A fresh expert policy by name (see module docstring)."""
    from ckmtool.planners import GreedyPolicy, OraclePlanner

    if name == "greedy":
        return GreedyPolicy()
    if name == "planner":
        return OraclePlanner()
    raise UserError(f"unknown imitation expert {name!r}; choose one of {', '.join(EXPERTS)}")


class _Labeller:
    """A roll-out policy: the expert labels every state, the actor (if any) chooses the action.

    ``seen`` is the last observation as the actor sees it (``transform(obs)``), ``labels`` the
    expert's actions in the actor's frame (``frame.from_env`` of the seen
    observation; the environment's without a frame); the actor's actions are turned into the
    environment's with ``frame.to_env`` before the step."""

    def __init__(self, expert, actor, transform, frame=None):
        self.expert, self.actor, self.transform, self.frame = expert, actor, transform, frame
        self.labels = self.seen = None

    def begin(self, config, true_m, reported_m) -> None:
        self.expert.begin(config, true_m, reported_m)

    def predict(self, obs, deterministic: bool = True):
        env_labels, _ = self.expert.predict(obs)
        self.seen = seen = obs if self.transform is None else self.transform(obs)
        self.labels = env_labels if self.frame is None else self.frame.from_env(seen, env_labels)
        if self.actor is None:
            return env_labels, None
        out = self.actor.predict(seen, deterministic=True)[0]
        return (out if self.frame is None else self.frame.to_env(seen, out)), None


def collect(
    config,
    layouts,
    *,
    actor=None,
    transform: Callable[[np.ndarray], np.ndarray] | None = None,
    expert: str = "greedy",
    batch: int = 50,
    frame=None,
) -> tuple[Demonstrations, float]:
    """Fly ``layouts`` (the expert, or ``actor`` if given) and return the expert-labelled states and
    the success rate of the flights.

    ``actor`` is anything with ``predict(obs, deterministic)`` (an SB3 model); it sees
    ``transform(obs)``; the stored observations are transformed the same way. With a ``frame``
    (:class:`ckmtool.env.frames.TargetHeading`) the actor acts, and the labels are stored, in it.
    """
    obs_parts, act_parts = [], []
    labeller = _Labeller(make_expert(expert), actor, transform, frame)

    def record(raw_obs, active):  # after the labeller's predict on the same observations
        obs_parts.append(np.asarray(labeller.seen, dtype=np.float32)[active])
        act_parts.append(np.asarray(labeller.labels, dtype=np.float32)[active])

    episodes, _ = rollout(labeller, config, layouts, batch=batch, on_step=record)
    demos = Demonstrations(np.concatenate(obs_parts), np.concatenate(act_parts))
    return demos, float(episodes.success.mean())


def imitation_loss(mu: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Per-sample loss of mean actions ``mu [m, 4]`` against expert actions (see module docstring).

    Squared error on every :class:`~ckmtool.env.spaces.ActionCodec` entry but the heading, which is
    measured on the circle (elevation and power: the entries from ``ELEVATION`` on).
    """
    a, h, rest = ActionCodec.ACCEL, ActionCodec.HEADING, slice(ActionCodec.ELEVATION, None)
    heading = (2.0 / np.pi**2) * (1.0 - torch.cos(np.pi * (mu[:, h] - target[:, h])))
    return (mu[:, a] - target[:, a]) ** 2 + heading + ((mu[:, rest] - target[:, rest]) ** 2).sum(dim=1)


def actor_mean(policy, obs: torch.Tensor) -> torch.Tensor:
    """Mean action of an SB3 ``ActorCriticPolicy`` (before clipping to the action space)."""
    features = policy.extract_features(obs, policy.pi_features_extractor)
    return policy.action_net(policy.mlp_extractor.forward_actor(features))


def actor_parameters(policy) -> list[torch.nn.Parameter]:
    """The actor's weights (hidden layers and mean head) of an SB3 ``ActorCriticPolicy`` with separate networks."""
    return list(policy.mlp_extractor.policy_net.parameters()) + list(policy.action_net.parameters())


def fit_actor(
    policy,
    demos: Demonstrations,
    *,
    epochs: int,
    lr: float,
    batch_size: int = 512,
    seed: int = 0,
    optimizer: torch.optim.Optimizer | None = None,
) -> float:
    """Fit the actor's mean to ``demos`` with Adam; returns the last epoch's mean loss.

    ``optimizer`` (an Adam over :func:`actor_parameters`) carries its moment estimates from one
    DAgger refit to the next; without it each call starts a fresh Adam with learning rate ``lr``.
    """
    opt = optimizer if optimizer is not None else torch.optim.Adam(actor_parameters(policy), lr=lr)
    obs = torch.as_tensor(demos.obs, dtype=torch.float32)
    target = torch.as_tensor(demos.actions, dtype=torch.float32)
    gen = torch.Generator().manual_seed(int(seed))
    policy.set_training_mode(True)
    loss_sum = 0.0
    for _ in range(epochs):
        perm = torch.randperm(len(obs), generator=gen)
        loss_sum = 0.0
        for start in range(0, len(obs), batch_size):
            idx = perm[start : start + batch_size]
            loss = imitation_loss(actor_mean(policy, obs[idx]), target[idx]).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            loss_sum += float(loss.detach()) * len(idx)
    policy.set_training_mode(False)
    return loss_sum / max(len(obs), 1)


SELECTIONS = ("best", "last")
"""Which DAgger iterate the warm start keeps: the one whose own flights succeeded most, or the last."""


def warm_start_rounds(dagger_rounds: int, select: str) -> int:
    """Rounds :func:`warm_start` flies: the cloning, the DAgger rounds, and with ``select="best"``
    (and DAgger on) one more that scores the last refit."""
    return dagger_rounds + 1 + (select == "best" and dagger_rounds > 0)


def warm_start(
    model,
    config,
    *,
    missions: int,
    dagger_rounds: int,
    dagger_missions: int,
    epochs: int,
    lr: float,
    seed: int,
    dagger_epochs: int | None = None,
    expert: str = "greedy",
    transform: Callable[[np.ndarray], np.ndarray] | None = None,
    batch: int = 50,
    batch_size: int = 512,
    select: str = "best",
    frame=None,
    on_round: Callable[[int], None] | None = None,
) -> list[dict]:
    """Behaviour cloning on ``missions`` expert flights, then ``dagger_rounds`` DAgger rounds (module docstring).

    ``model`` is an SB3 PPO model whose actor is fitted in place; ``config`` the training env's
    :class:`~ckmtool.env.core.MissionConfig`. The cloning fit makes ``epochs`` passes, every DAgger
    refit ``dagger_epochs`` (default ``epochs``) from the previous round's weights, with minibatches of
    ``batch_size`` and one Adam whose moments carry over from round to round (a fresh Adam each
    round restarted its step-size estimates and was measured to collapse some rounds).
    Layout seeds ``[seed, round]`` keep every round's layouts distinct. ``frame`` is the actor's
    action frame (:mod:`ckmtool.env.frames`; None: the environment's).

    ``select``: ``"last"`` keeps the last refit's actor. ``"best"`` (Ross et al. 2011, Thm. 3.2: the
    guarantee is for the best policy of the sequence, chosen on held-out roll-outs) keeps the actor
    whose own flights succeeded most -- round r's flights measure the actor fitted in round r - 1, and
    one more round of ``dagger_missions`` flights (layouts of their own, no refit) measures the last
    one; ties go to the later actor. Training layouts only: the evaluation's layouts stay unseen.

    Returns one dict per round (written to ``policy.json``): who flew, how many missions, their
    success rate, the labelled pairs so far, the fit's passes and loss (0 and None for the scoring
    round), and ``kept`` (True for the round whose fitted actor the warm start returns).
    """
    if select not in SELECTIONS:
        raise UserError(f"unknown DAgger selection {select!r}; choose one of {', '.join(SELECTIONS)}")
    report = []
    scene, n_users, heights = config.scene, config.n_users, config.scenario.user_height_m

    def layouts(round_: int, n: int):
        return make_layouts(
            scene,
            n,
            int(np.random.SeedSequence([seed, round_]).generate_state(1)[0]),
            n_users=n_users,
            height_m=heights,
        )

    policy = model.policy
    opt = torch.optim.Adam(actor_parameters(policy), lr=lr)
    snapshots: list[dict] = []  # actor weights after each round's fit (select="best")
    scoring = warm_start_rounds(dagger_rounds, select) > dagger_rounds + 1
    demos = None
    for r in range(
        warm_start_rounds(dagger_rounds, select)
    ):  # round 0: the expert flies (cloning); then the actor
        n = missions if r == 0 else dagger_missions
        actor = None if r == 0 else model
        new, success = collect(
            config, layouts(r, n), actor=actor, transform=transform, expert=expert, batch=batch, frame=frame
        )
        demos = new if demos is None else demos.extend(new)
        row = {"round": r, "flown_by": expert if r == 0 else "actor", "missions": n, "success": success}
        if r <= dagger_rounds:
            passes = epochs if r == 0 or dagger_epochs is None else dagger_epochs
            loss = fit_actor(
                policy, demos, epochs=passes, lr=lr, batch_size=batch_size, seed=seed + r, optimizer=opt
            )
            if scoring:
                snapshots.append({k: v.detach().clone() for k, v in policy.state_dict().items()})
        else:
            passes, loss = 0, None
        report.append({**row, "pairs": len(demos), "epochs": passes, "loss": loss, "kept": False})
        if on_round is not None:
            on_round(r + 1)
    kept = len(report) - 1 - scoring
    if scoring:
        # the actor fitted in round k flew round k + 1; the last index wins ties
        scores = [report[k + 1]["success"] for k in range(dagger_rounds + 1)]
        kept = max(range(len(scores)), key=lambda k: (scores[k], k))
        policy.load_state_dict(snapshots[kept])
    report[kept]["kept"] = True
    return report
