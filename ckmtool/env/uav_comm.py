"""The gymnasium environment ``ckmtool/UavComm-v0`` (one mission; physics in :mod:`ckmtool.env.core`)."""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from ckmtool.env.core import ConfigViews, MissionBatch, make_config


class UavCommEnv(ConfigViews, gym.Env):
    r"""A UAV base station serves ground users (GUs) and flies home, deciding with imperfect channel knowledge.

    Paper: "Positioning Error Compensation by Channel Knowledge Map in UAV Communication Missions",
    Sec. III-B/C ("MDP Formulation"); README "The mission as an MDP". Choices not fixed by the paper are marked
    **(choice)**.

    ## Description

    A UAV starts at ``q0 = (0, 0, H_min) = (0, 0, 250) m`` at rest and must deliver a payload of
    ``eta = 26 Mbit`` to each of ``n_users`` GUs (FDMA, ``B = 1 MHz`` each), then return home, as fast
    as possible. The UAV knows only the **reported** GU positions (true position + GPS error of the
    given CEP, :func:`ckmtool.positioning.report_positions`) and decides with its channel
    **knowledge**; the **world** (:func:`ckmtool.channel.world_gain_db` at the TRUE positions)
    decides whether bits actually flow.

    Kinematics, eqs. (1)-(2), slot ``dt = 1 s``::

        q[t+1] = q[t] + V[t] dt (cos th cos ph, sin th cos ph, sin ph)
        V[t+1] = clip(V[t] + a[t] dt, 0, v_max = 50 m/s)

    ``x, y`` are clipped to ``[0, 1000] m`` and the altitude to ``[250, 750] m``; every slot in which
    any coordinate was clipped counts as ONE boundary hit **(choice)**.

    Communication in each slot, for GU ``i`` (linear powers; ``G`` = gain):

    * belief: ``G_hat_i`` = the knowledge's gain at the reported position (see ``knowledge``);
    * association: ``alpha_i = 1`` iff ``P_T,i * G_hat_i >= P_min = -70 dBm`` and ``eta_i > 0``;
    * truth: ``P_R,i = P_T,i * G_i`` with ``G_i`` the world gain at the true position. If
      ``alpha_i = 1`` and ``P_R,i >= P_min``, ``B log2(1 + P_R,i / sigma^2) dt`` bits are delivered
      (``sigma^2 = -104 dBm``; ``eta_i`` floors at 0); if ``alpha_i = 1`` but ``P_R,i < P_min`` the
      attempt fails (``failed_attempts += 1``) and no bits flow.

    Power (``power``):

    * ``"action"``: one transmit power for all users, ``P_T = (u_3 + 1) / 2 * P_max`` (linear, P_max
      = 26 dBm), spent on each associated user: ``P_T,i = P_T`` if ``alpha_i = 1`` else 0.
    * ``"schedule"`` (online power scheduling; default for ``pec``): ``P_T,i = P_max`` when the
      believed received power at P_max clears the threshold, ``P_max * G_hat_i >= P_min`` (for
      ``pec``, ``G_hat_i`` is the median of the uncertainty interval; the paper's
      ``I_med >= P_max - P_min`` is read as ``P_max + I_med >= P_min``), else 0; 0 once
      ``eta_i = 0``. The power action ``u_3`` is ignored.

    Energy, counted two ways (both in ``info`` and in every evaluation):

    * ``energy_j = sum_t sum_i P_T,i[t] dt`` **(choice, link energy)**: power spent only on the
      links that carry payload (associated users in ``action`` mode, scheduled users in ``schedule``
      mode); power on bands nobody receives is not counted.
    * ``transmitter_energy_j = sum_t P_T[t] dt`` **(the paper's reading, transmitter energy)**: one
      transmitter power per slot, as the paper's Fig. 10 plots it (``transmitter_power_w``). In
      ``action`` mode it is the action's ``P_T`` in every slot, whether or not any user is served
      or has payload left -- the waste of Fig. 10 (a), since no reward term penalises power; in
      ``schedule`` mode it is ``P_max`` in the slots where the schedule keeps at least one link and
      0 where it gives every link up (Fig. 10 (b)).

    Order within a step **(choice)**: (1) the action sets ``a, th, ph, P_T``; (2) the UAV moves with
    the current speed ``V[t]`` (eq. 1) and is clipped; (3) ``V`` updates (eq. 2); (4) ``t += 1``;
    (5) reported positions are redrawn if ``report_every_step``; (6) association, power and delivery
    are evaluated at the NEW position; (7) reward and episode end. A UAV at rest therefore moves
    only from its second step on.

    ## Observation Space

    ``Box(0, 1, (6 + 6 n_users,), float32)`` -- 96 values for 15 users; every entry is clipped to
    [0, 1]. ``(Lx, Ly, Lz) = scenario.size_m = (1000, 1000, 750) m``; ``D = sqrt(Lx^2 + Ly^2 + Lz^2)``
    = 1600.8 m is the scene diagonal. The layout is :class:`ckmtool.env.spaces.ObsLayout` (named
    offsets, views, encoding; ``tests/test_spaces.py`` checks this table against it).

    | Index        | Observation                                  | Scaling                    | Unit  |
    |--------------|----------------------------------------------|----------------------------|-------|
    | 0            | UAV x                                        | x / Lx                     | m     |
    | 1            | UAV y                                        | y / Ly                     | m     |
    | 2            | UAV altitude z                               | (z - H_min) / (H_max - H_min) | m  |
    | 3            | speed V                                      | V / v_max                  | m/s   |
    | 4            | heading theta of the last action (0 at reset)| theta / (2 pi)             | rad   |
    | 5            | elevation phi of the last action (0 at reset)| (phi + pi/2) / pi          | rad   |
    | 6 + 6i       | GU i reported x                              | x_i / Lx                   | m     |
    | 7 + 6i       | GU i reported y                              | y_i / Ly                   | m     |
    | 8 + 6i       | GU i reported z                              | z_i / Lz                   | m     |
    | 9 + 6i       | GU i association alpha_i in the last slot    | 0 or 1                     | -     |
    | 10 + 6i      | GU i remaining payload eta_i                 | eta_i / 26 Mbit            | bit   |
    | 11 + 6i      | distance UAV -> GU i (reported position)     | d_i / D                    | m     |

    ### Link feedback

    With ``link_feedback=True`` (off by default and in the paper) each user block also carries what
    a base station knows after a slot, so the observation is ``Box(0, 1, (6 + 8 n_users,), float32)``
    (126 values for 15 users): the six fields above at ``6 + 8i`` ... ``11 + 8i``, then

    | Index        | Observation                                  | Scaling                    | Unit  |
    |--------------|----------------------------------------------|----------------------------|-------|
    | 12 + 8i      | GU i bits delivered in the last slot         | bits_i / 26 Mbit           | bit   |
    | 13 + 8i      | GU i link state in the last slot             | 0 not tried, 0.5 failed, 1 delivered | - |

    "failed": associated (``alpha_i = 1``) but nothing delivered (belief above, truth below P_min);
    both are 0 at reset. Without it nothing in the observation tells the UAV that bits stopped
    flowing (README, "The mission as an MDP").

    ## Action Space

    ``Box(-1, 1, (4,), float32)``; actions are clipped to [-1, 1] inside ``step``. The mapping is
    :class:`ckmtool.env.spaces.ActionCodec` (``decode`` in the env, ``encode`` in the planners).

    | Index | Action                 | Physical value                          | Unit   |
    |-------|------------------------|-----------------------------------------|--------|
    | 0     | acceleration a         | u * a_max = u * 20                      | m/s^2  |
    | 1     | heading theta          | (u + 1) * pi in [0, 2 pi]; -1 -> +x, 0 -> -x | rad |
    | 2     | elevation phi          | u * pi / 2 in [-pi/2, pi/2]; +1 climbs  | rad    |
    | 3     | transmit power P_T     | (u + 1) / 2 * P_max (linear; ignored when ``power="schedule"``) | W |

    ## Reward

    ``R = R1 + R2 + R3`` (paper Sec. III-C), with ``t`` the slot index AFTER the step (1 after the
    first step) **(choice)**:

    * ``R1 = -r1 * (boundary hits in this step)`` (0 or 1, see above), ``r1 = 1e-6``;
    * ``R2 = r2 * N_new * (T_max - t)``, ``N_new`` = users whose payload reached 0 in this slot,
      ``r2 = 0.0012``;
    * ``R3 = r3 * (T_max - t)`` in the step in which all payloads are done and the UAV is within
      ``home_radius_m`` of ``q0`` (the success step), ``r3 = 0.005``.

    ``info["reward_terms"]`` gives the three terms (``boundary``, ``served``, ``home``).

    ## Starting State

    UAV at ``q0`` with ``V = 0``, ``theta = phi = 0``; all payloads 26 Mbit; ``alpha = 0``. True GU
    positions are drawn per episode by ``scene.sample_ground_users`` (heights
    ``scenario.user_height_m``, never inside a building); reported positions are drawn once per
    episode from the CEP error model (every slot with ``report_every_step=True``). Both come from
    ``self.np_random`` only. ``reset(options={"gu_true_position_m": [n_users, 3],
    "gu_reported_position_m": [n_users, 3]})`` imposes a layout (common random numbers across
    policies); the reported positions may be left out (then drawn), the true ones may not. With
    ``report_every_step=True`` and CEP > 0 an imposed reported layout holds for the reset
    observation only.

    ## Episode End

    * ``terminated``: success -- every payload delivered and the UAV within ``home_radius_m`` of
      ``q0`` (``info["is_success"]``).
    * ``truncated``: ``t = T_max = 160`` slots without success.

    ## Arguments

    * ``knowledge`` -- ``"oracle"`` (world model at TRUE positions: upper bound), ``"los"``
      (Al-Hourani LoS-probability model, urban preset, at reported positions), ``"ckm"`` (plain CKM,
      flag 0), ``"os"`` (robust CKM, flag 1 when CEP > 0, power from the action), ``"pec"`` (robust
      CKM, flag 1 when CEP > 0: median of ``uncertainty_k`` predictions at positions drawn from the
      CEP model around the reported one, :func:`ckmtool.ckm.uncertainty.gain_interval`, with online
      power scheduling). ``oracle`` and ``los`` need no artifact.
    * ``ckm_path`` / ``ckm`` -- a CKM folder (``Ckm.load``) or an already-loaded CKM (anything with
      ``kind`` and the :class:`ckmtool.predictor.GainPredictor` method
      ``predict_gain_db(uav_m, gu_m, *, ctx)``); required by ``ckm`` (kind
      ``plain``), ``pec`` and ``os`` (kind ``robust``); ignored by ``oracle`` and ``los``.
    * ``cep_m`` (0), ``convention`` (``"paper"``) -- GPS error of the reported positions.
    * ``scene`` -- the city (default: ``Scene.random(SceneParams(), np.random.default_rng(0))``).
    * ``n_users`` -- number of GUs (default ``scenario.n_users`` = 15).
    * ``power`` -- ``"action"`` or ``"schedule"`` (default: ``"schedule"`` for ``pec``, else ``"action"``).
    * ``r1``, ``r2``, ``r3`` -- reward factors (paper Fig. 9: 1e-6, 0.0012, 0.005).
    * ``home_radius_m`` -- "home" radius around ``q0`` **(choice, 25 m)**: half a slot at full speed,
      reachable by braking in the last slots.
    * ``report_every_step`` -- redraw the reported positions every slot (default: once per episode).
    * ``uncertainty_k`` -- samples per user for ``pec`` (16; 1 when CEP = 0).
    * ``scenario``, ``radio``, ``kinematics``, ``channel_options`` -- :mod:`ckmtool.config` dataclasses.
    * ``link_feedback`` -- add the link feedback to each user block (see above; default False).
    * ``predictor`` -- any :class:`ckmtool.predictor.GainPredictor` as the UAV's belief instead of
      the one ``knowledge`` builds (``knowledge`` then only names the run and picks ``power``).
    * ``channel_params`` -- the world model's constants (:class:`ckmtool.channel.ChannelParams`,
      ``base.channel_model``); ``world`` -- another :class:`ckmtool.channel.ChannelModel` of ``scene``
      as the true channel (default: :class:`ckmtool.channel.World` built from the settings above).

    Settings are readable as ``env.config`` (:class:`~ckmtool.env.core.MissionConfig`) and
    ``env.knowledge``, ``env.cep_m``, ``env.scene``, ``env.n_users``, ``env.radio``, ``env.home_m``, ...

    ``info`` (reset and every step): ``uav_position_m``, ``home_m``, ``speed_mps``, ``flight_time_s``, ``t``,
    ``served`` (GUs done), ``energy_j``, ``transmitter_energy_j``, ``failed_attempts``, ``boundary_hits``
    (cumulative), ``transmitter_power_w`` (this slot),
    ``gu_true_position_m``, ``gu_reported_position_m``, ``association``, ``transmit_power_w`` and
    ``bits_delivered`` (per user, this slot), ``payload_left_bits``, ``reward_terms``, ``is_success``.

    >>> import numpy as np, gymnasium as gym, ckmtool.env
    >>> env = gym.make("ckmtool/UavComm-v0", knowledge="oracle")
    >>> obs, info = env.reset(seed=0)
    >>> obs.shape, info["uav_position_m"].tolist()
    ((96,), [0.0, 0.0, 250.0])
    >>> obs, reward, terminated, truncated, info = env.step(np.array([1, -1, 0, 1], dtype=np.float32))
    >>> info["speed_mps"]
    20.0
    """

    metadata = {"render_modes": []}

    def __init__(self, knowledge: str = "oracle", **kwargs):
        self.config = make_config(knowledge, **kwargs)
        self._batch = MissionBatch(self.config, 1)
        self.observation_space = self.config.observation_space()
        self.action_space = self.config.action_space()
        self.render_mode = None

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._batch.reset_rows([0], [self.np_random], [options])
        return self._batch.observation()[0], self._batch.info(0)

    def step(self, action):
        reward, terminated, truncated = self._batch.step(np.asarray(action)[None], [self.np_random])
        obs = self._batch.observation()[0]
        return obs, float(reward[0]), bool(terminated[0]), bool(truncated[0]), self._batch.info(0)
