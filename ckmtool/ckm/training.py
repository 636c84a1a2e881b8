"""Training of plain and robust CKMs, incremental update, checkpoint/resume, data splits.

Robust training (paper, Sec. III-A: "noises are added to half of the input samples ... this article
labels them differently and include these labels as additional input features"): in every batch a
random ``noisy_fraction`` of the rows get CEP noise on the GU position (``report_positions``,
clipped to the scene) and flag = 1, while the label stays the gain at the *true* position, so the
network learns the expected gain given a noisy fix. Plain training uses clean inputs and flag = 0.

Validation is scored twice each epoch: on clean inputs (flag 0) and on noisy inputs at ``cep_m``
(noise drawn once from the seed, so every epoch and every resume sees the same noisy set; flag 1 for
a robust CKM, 0 for a plain one). Early stopping and the learning-rate schedule follow the mean of
the two RMSEs for a robust CKM (it must serve both kinds of input), and the clean RMSE for a plain
CKM (which is only meant for exact positions) **(choice)**; the weights of the best epoch are
returned.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from dataclasses import field as dataclass_field
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from ckmtool.artifacts import make_dirs
from ckmtool.ckm.architecture import MapArchitecture, architecture_class, error_input_value, takes_cep
from ckmtool.ckm.field import FieldArchitecture, fit_kriged_field
from ckmtool.ckm.model import KINDS, Ckm, CkmArchitecture, _check_int, state_dict_hash
from ckmtool.errors import UserError
from ckmtool.positioning import CONVENTIONS, report_positions
from ckmtool.schemas import GU_COLUMNS, LOG_COLUMNS, LOG_TIMING, UAV_COLUMNS

CEP_STEP_M = 0.5
"""Step of the training CEPs of a map with a CEP input (rows of one CEP are noised together). [m]"""
MAX_TRAIN_CEP_M = 1000.0
"""Largest ``cep_max_m``. [m]"""
REQUIRED_COLUMNS = (*UAV_COLUMNS, *GU_COLUMNS, "gain_db", "gu_id", "scene_id")
EVAL_BATCH_ROWS = 8192
CHECKPOINT_NAME = "checkpoint.pt"


@dataclass(frozen=True)
class CkmTrainConfig:
    """How a CKM is trained: the ``train_ckm.model`` subsection of ``params.yaml``."""

    kind: str = "robust"
    """'robust' (CEP noise on a share of the inputs, flagged) or 'plain' (clean inputs only)."""
    cep_m: float = 5.0
    """CEP of the training noise (robust) and of the noisy validation score (both kinds). [m]"""
    convention: str = "paper"
    """CEP convention: 'paper', 'circular' or 'spherical' (see ckmtool.positioning)."""
    noisy_fraction: float | None = None
    """Share of each batch given noisy GU positions (robust only); None: :attr:`noisy_share`'s default,
    the paper's half for a map with the noise flag, a quarter for a map with the CEP input."""
    cep_max_m: float = 25.0
    """Robust map with a CEP input (``field.error_input: cep``): each noisy row's CEP is drawn
    uniformly in (0, cep_max_m] (in steps of :data:`CEP_STEP_M`), and the map is told it. [m]"""
    epochs: int = 60
    """Maximum number of passes over the training data."""
    batch_size: int = 1024
    """Rows per optimiser step."""
    lr: float = 1e-3
    """Initial learning rate of AdamW."""
    weight_decay: float = 1e-5
    """AdamW decoupled weight decay."""
    patience: int = 8
    """Stop after this many epochs without a better validation score."""
    lr_decay_factor: float = 0.5
    """Multiply the learning rate by this when the validation score stalls (1 = constant)."""
    lr_decay_patience: int = 3
    """Epochs without improvement before the learning rate is decayed."""
    arch: str = "field"
    """CKM architecture: 'field' (the default: free space + city features + learned position grids,
    shaped by ``field``; ckmtool.ckm.field) or 'paper' (the paper's residual MLP on positions + scene
    encoding, shaped by ``architecture``; the reproduction reference), or a registered one
    (ckmtool.ckm.architecture.register_architecture, built with its defaults)."""
    field: FieldArchitecture = dataclass_field(default_factory=FieldArchitecture)
    """Shape of the 'field' CKM (``train_ckm.model.field``; used with ``arch: field``)."""
    architecture: CkmArchitecture = dataclass_field(default_factory=CkmArchitecture)
    """Shape of the 'paper' network and of its scene encoding (``train_ckm.model.architecture``)."""

    def __post_init__(self):
        if self.kind not in KINDS:
            raise UserError(f"kind must be one of {', '.join(KINDS)}, got {self.kind!r}")
        if self.convention not in CONVENTIONS:
            raise UserError(f"convention must be one of {', '.join(CONVENTIONS)}, got {self.convention!r}")
        names = ("cep_m", "cep_max_m", "lr", "weight_decay", "lr_decay_factor")
        for name in (*names, *(("noisy_fraction",) if self.noisy_fraction is not None else ())):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise UserError(f"{name} must be a finite number, got {value!r}")
        if self.cep_m < 0:
            raise UserError(f"cep_m must be >= 0 m, got {self.cep_m}")
        if not 0 < self.cep_max_m <= MAX_TRAIN_CEP_M:
            raise UserError(f"cep_max_m must be in (0, {MAX_TRAIN_CEP_M:g}] m, got {self.cep_max_m}")
        if self.noisy_fraction is not None and not 0 <= self.noisy_fraction <= 1:
            raise UserError(f"noisy_fraction must be in [0, 1], got {self.noisy_fraction}")
        if self.lr <= 0:
            raise UserError(f"lr must be > 0, got {self.lr}")
        if self.weight_decay < 0:
            raise UserError(f"weight_decay must be >= 0, got {self.weight_decay}")
        if not 0 < self.lr_decay_factor <= 1:
            raise UserError(f"lr_decay_factor must be in (0, 1], got {self.lr_decay_factor}")
        _check_int("epochs", self.epochs, 1)
        _check_int("batch_size", self.batch_size, 2)  # BatchNorm needs 2 rows
        _check_int("patience", self.patience, 1)
        _check_int("lr_decay_patience", self.lr_decay_patience, 1)
        if not isinstance(self.architecture, CkmArchitecture):
            raise UserError(f"architecture must be a CkmArchitecture, got {type(self.architecture).__name__}")
        architecture_class(self.arch)  # a registered architecture, or one line naming them
        if not isinstance(self.field, FieldArchitecture):
            raise UserError(f"field must be a FieldArchitecture, got {type(self.field).__name__}")

    @property
    def noisy_share(self) -> float:
        """The share of noisy rows: :attr:`noisy_fraction`, or by default the paper's 0.5 ("half of
        the input samples") for a map with the binary noise flag and 0.25 for a map with the CEP input
        (``field.error_input: cep``), whose exact-position accuracy a half costs (docs/ckm.md)."""
        if self.noisy_fraction is not None:
            return float(self.noisy_fraction)
        return 0.25 if takes_cep(self.network) else 0.5

    @property
    def network(self) -> MapArchitecture:
        """The architecture ``arch`` selects: the section its ``config_section`` names
        (``architecture`` for paper, ``field`` for field), or the registered class's defaults."""
        cls = architecture_class(self.arch)
        arch = getattr(self, cls.config_section) if cls.config_section else cls()
        if self.kind != "robust" and getattr(arch, "exact_average", False):
            arch = arch.exact_network  # a plain map has no exact-position part: it is one
        return arch

    def record(self) -> dict:
        """The parameters as one flat dict, as ``training.config`` of ``ckm.json`` and the checkpoint fingerprint.

        The optimiser and noise parameters, then the architecture's ``config_record``: for ``paper``
        its fields in place of ``architecture`` and no ``arch`` / ``field`` keys -- exactly the layout
        (and key order) written before the architecture was nested and before ``arch`` existed, so
        paper checkpoints still resume; for ``field`` (and a registered architecture) ``arch`` and
        the shape nested under the architecture's name.
        """
        flat = asdict(self)
        for key in ("architecture", "arch", "field"):
            flat.pop(key)
        return {**flat, **self.network.config_record()}


# ---------------------------------------------------------------------- data
def check_frame(df: pd.DataFrame, scenes: dict, name: str = "data") -> None:
    """Raise ``ValueError`` unless ``df`` is a non-empty CKM table whose scenes are all in ``scenes``."""
    if not isinstance(df, pd.DataFrame):
        raise UserError(f"{name} must be a pandas DataFrame, got {type(df).__name__}")
    missing = [c for c in REQUIRED_COLUMNS if c not in df.columns]
    if missing:
        raise UserError(f"{name} needs columns {list(REQUIRED_COLUMNS)}, missing {missing}")
    if len(df) == 0:
        raise UserError(f"{name} has no rows")
    numeric = df[UAV_COLUMNS + GU_COLUMNS + ["gain_db"]].to_numpy(dtype=float)
    if not np.all(np.isfinite(numeric)):
        raise UserError(f"{name} contains NaN or infinite positions or gains")
    unknown = sorted(set(df["scene_id"].astype(str).unique()) - set(scenes))
    if unknown:
        raise UserError(f"{name} has scene_id(s) {unknown} not among the scenes given ({sorted(scenes)})")
    for sid, scene in scenes.items():
        if scene.scene_id != sid:
            raise UserError(f"scenes[{sid!r}] is a scene with id {scene.scene_id}: keys must be scene ids")


def data_hash(*frames: pd.DataFrame) -> str:
    """Content hash of CKM tables (positions, gains, user ids and scene ids, in row order)."""
    h = hashlib.sha256()
    for df in frames:
        h.update(np.ascontiguousarray(df[UAV_COLUMNS + GU_COLUMNS + ["gain_db"]].to_numpy("<f8")).tobytes())
        h.update(np.ascontiguousarray(df["gu_id"].to_numpy("<i8")).tobytes())
        h.update("\n".join(df["scene_id"].astype(str)).encode())
        h.update(b"#")
    return h.hexdigest()[:16]


class _Table:
    """A CKM table turned into arrays: positions, per-row scene index and extent, labels."""

    def __init__(self, df: pd.DataFrame, scenes: dict, arch, frequency_hz: float | None):
        sid = df["scene_id"].astype(str).to_numpy()
        self.scene_ids, index = np.unique(sid, return_inverse=True)
        self.index = torch.from_numpy(index.astype(np.int64))
        self.sizes = np.array([scenes[s].size_m for s in self.scene_ids], dtype=np.float64)
        self.scene_of_row = index
        self.uav_m = df[UAV_COLUMNS].to_numpy(np.float64)
        self.gu_m = df[GU_COLUMNS].to_numpy(np.float64)
        self.gain_db = df["gain_db"].to_numpy(np.float64)
        self.scenes = [scenes[s] for s in self.scene_ids]
        self.prepared = [arch.scene_inputs(scene) for scene in self.scenes]
        self.stack = arch.stack(self.prepared)  # what the network's prepare() takes, per scene
        self.arch, self.frequency_hz = arch, frequency_hz

    def __len__(self) -> int:
        return len(self.gain_db)

    def inputs(self, gu_m: np.ndarray, flag, rows=slice(None)) -> tuple[np.ndarray, np.ndarray]:
        """Network inputs ``[n, k]`` and fixed gain term ``[n]`` (dB) of ``rows``, with GU positions ``gu_m``.

        ``gu_m`` (and an array ``flag``) are already row-selected; rows of every scene get that
        scene's inputs (``row_inputs`` of the architecture).
        """
        uav = self.uav_m[rows]
        flag = np.broadcast_to(np.asarray(flag, dtype=np.float64).reshape(-1), (len(uav),))
        scene_of = self.scene_of_row[rows]
        if len(self.scenes) == 1:
            return self.arch.row_inputs(uav, gu_m, flag, self.scenes[0], self.prepared[0], self.frequency_hz)
        x, base = None, np.zeros(len(uav))
        for s, scene in enumerate(self.scenes):
            sel = np.flatnonzero(scene_of == s)
            if not len(sel):
                continue
            xs, bs = self.arch.row_inputs(
                uav[sel], gu_m[sel], flag[sel], scene, self.prepared[s], self.frequency_hz
            )
            if x is None:
                x = np.empty((len(uav), xs.shape[1]), dtype=xs.dtype)
            x[sel], base[sel] = xs, bs
        return x, base

    def reported(self, rows: np.ndarray, cep_m: float, convention: str, rng) -> np.ndarray:
        """Noisy GU positions of ``rows``: CEP error, clipped to each row's scene."""
        out = np.empty((len(rows), 3))
        scene_of = self.scene_of_row[rows]
        for s in np.unique(scene_of):
            sel = scene_of == s
            out[sel] = report_positions(self.gu_m[rows[sel]], cep_m, convention, rng, tuple(self.sizes[s]))
        return out


def _noisy_rows(n: int, batch_size: int, fraction: float) -> np.ndarray:
    """Mask of the rows that get noise: the first round(fraction * len) rows of every batch.

    Rows are already in random order, so this is a uniformly random subset of each batch with an
    exact share (the paper's "half of the input samples").
    """
    i = np.arange(n)
    batch_len = np.minimum(batch_size, n - (i // batch_size) * batch_size)
    return (i % batch_size) < np.round(fraction * batch_len)


def _rmse_db(model: torch.nn.Module, table: _Table, inputs: tuple, mean: float, std: float) -> float:
    """Validation RMSE [dB] of ``model`` on the table's rows, given their ``(x, base_db)`` inputs."""
    x, base = inputs
    model.eval()
    se = 0.0
    with torch.inference_mode():
        proj = model.prepare(table.stack)
        for start in range(0, len(x), EVAL_BATCH_ROWS):
            sl = slice(start, start + EVAL_BATCH_ROWS)
            pred = model.forward_rows(torch.from_numpy(x[sl]), proj, table.index[sl]).numpy()
            se += float(np.sum((pred.astype(np.float64) * std + mean + base[sl] - table.gain_db[sl]) ** 2))
    return math.sqrt(se / len(x))


def _clone_state(model: torch.nn.Module) -> dict:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


# ---------------------------------------------------------------------- checkpoints
def _save_checkpoint(path: Path, state: dict) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        torch.save(state, tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _load_checkpoint(path: Path, fingerprint: str) -> dict | None:
    """The checkpoint at ``path`` if it exists, is readable and belongs to this run; else None."""
    if not path.is_file():
        return None
    try:
        state = torch.load(path, map_location="cpu", weights_only=True)
    except Exception:  # unreadable (e.g. killed mid-write by an older tool): start afresh
        return None
    if not isinstance(state, dict) or state.get("fingerprint") != fingerprint:
        return None
    return state


# ---------------------------------------------------------------------- training
def train_ckm(
    train_df: pd.DataFrame,
    val_df: pd.DataFrame,
    scenes: dict,
    config: CkmTrainConfig,
    *,
    init_from: Ckm | None = None,
    checkpoint_dir: Path | None = None,
    on_epoch: Callable[[dict], None] | None = None,
    seed: int,
    frequency_hz: float | None = None,
    timings: dict | None = None,
) -> tuple[Ckm, pd.DataFrame]:
    """Train a CKM (or update one) and return it with the per-epoch log.

    Parameters
    ----------
    train_df, val_df : DataFrame
        CKM tables (columns ``REQUIRED_COLUMNS``); split them by user (:func:`split_by_user`).
    scenes : dict[str, Scene]
        Every scene the tables refer to, keyed by ``scene_id``.
    config : CkmTrainConfig
        Training parameters.
    init_from : Ckm, optional
        Incremental update: start from these weights and keep their label normalisation (its
        architecture must equal ``config.network``, and a field CKM's frequency ``frequency_hz``);
        the new CKM's scene list is the union.
    checkpoint_dir : Path, optional
        Where ``checkpoint.pt`` is written after every epoch. An existing checkpoint of the same
        run (same config, seed, data and initial weights) is resumed, and the result is identical
        to an uninterrupted run; a checkpoint of another run is ignored and overwritten.
    on_epoch : callable, optional
        Called with each log row (after the checkpoint is written), e.g. for a progress bar.
    seed : int
        Seeds weight initialisation (torch, on a forked RNG: the caller's global state is untouched),
        batch order and training noise (numpy), and the fixed validation noise.
    frequency_hz : float, optional
        Carrier frequency of the data (``base.radio.frequency_hz``); required with ``arch: field``
        (its free-space term and knife-edge features), recorded in the CKM. [Hz]
    timings : dict, optional
        Filled with the wall seconds the log does not hold: a robust map's exact-position part
        (``exact_part_s``: its epochs) and the choice of its limit (``exact_choice_s``).

    Returns
    -------
    (Ckm, DataFrame)
        The CKM with the best validation weights, and one log row per epoch (``LOG_COLUMNS`` and ``LOG_TIMING``).
    """
    if not isinstance(config, CkmTrainConfig):
        raise UserError(f"config must be a CkmTrainConfig, got {type(config).__name__}")
    _check_int("seed", seed, 0)
    check_frame(train_df, scenes, "train_df")
    check_frame(val_df, scenes, "val_df")
    arch = config.network
    if init_from is not None and init_from.architecture != arch:
        raise UserError(
            f"init_from is a {init_from.arch} CKM with architecture {init_from.architecture.to_json()} but "
            f"the config asks for {config.arch} with {arch.to_json()}; set the config's architecture to match"
        )
    if arch.needs_frequency:
        if frequency_hz is None or not frequency_hz > 0:
            raise UserError(
                f"a {arch.arch} CKM needs the carrier frequency_hz (> 0) of its data, got {frequency_hz!r}"
            )
        if init_from is not None and init_from.frequency_hz != float(frequency_hz):
            raise UserError(
                f"init_from was trained at {init_from.frequency_hz} Hz, the data are at {frequency_hz} Hz"
            )
    train, val = _Table(train_df, scenes, arch, frequency_hz), _Table(val_df, scenes, arch, frequency_hz)
    sizes = {tuple(s) for s in (*train.sizes, *val.sizes)} | set(init_from.scene_sizes_m if init_from else ())
    if arch.one_extent and len(sizes) > 1:
        raise UserError(f"a {arch.arch} CKM's grids cover one scene extent; the data have {sorted(sizes)} m")
    robust = config.kind == "robust"
    exact_part = robust and bool(getattr(arch, "exact_average", False))
    exact = None
    if exact_part:  # the exact-position part: trained exactly as the plain map of this seed
        exact, exact_log = train_ckm(
            train_df,
            val_df,
            scenes,
            replace(config, kind="plain"),
            init_from=None if init_from is None else _exact_of(init_from),
            checkpoint_dir=None if checkpoint_dir is None else Path(checkpoint_dir) / "exact",
            on_epoch=on_epoch,
            seed=seed,
            frequency_hz=frequency_hz,
        )
        if timings is not None:
            timings["exact_part_s"] = float(exact_log[LOG_TIMING].sum())

    # the label is gain = base(x) + mean + std * output, base the architecture's fixed term of the
    # row (0 for paper, -FSPL(d) for field)
    train_clean = train.inputs(train.gu_m, 0.0)
    if init_from is not None:
        mean, std = init_from.label_mean_db, init_from.label_std_db
    else:
        residual = train.gain_db - train_clean[1]
        mean, std = float(residual.mean()), float(residual.std())
        std = std if std > 1e-9 else 1.0
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = arch.build(tuple(train.sizes[0]))
    kriged = getattr(model, "kriged", False)
    if init_from is not None:
        model.load_state_dict(init_from.model.state_dict())
        if kriged:  # an update trains the learned grids again, and krigs its own users afterwards
            model.kriged_ready.zero_()
    init_hash = state_dict_hash(model.state_dict()) if init_from is not None else None
    if exact is not None:
        model.exact.load_state_dict(exact.model.state_dict())
    exact_hash = None if exact is None else state_dict_hash(model.exact.state_dict())

    rng = np.random.default_rng(np.random.SeedSequence([seed, 0]))
    val_rng = np.random.default_rng(np.random.SeedSequence([seed, 1]))
    val_clean = val.inputs(val.gu_m, 0.0)
    val_gu_noisy = val.reported(np.arange(len(val)), config.cep_m, config.convention, val_rng)
    noisy_value = error_input_value(arch, config.kind, config.cep_m, config.convention, noisy=True)
    val_noisy = val.inputs(val_gu_noisy, noisy_value)

    optimiser = torch.optim.AdamW(
        [p for p in model.parameters() if p.requires_grad], lr=config.lr, weight_decay=config.weight_decay
    )
    scheduler = torch.optim.lr_scheduler.ReduceLROnPlateau(
        optimiser, mode="min", factor=config.lr_decay_factor, patience=config.lr_decay_patience
    )

    tables_hash = data_hash(train_df, val_df)
    fingerprint = hashlib.sha256(
        json.dumps(
            {"config": config.record(), "seed": seed, "data": tables_hash, "init": init_hash}
            | ({"exact": exact_hash} if exact_hash else {}),
            sort_keys=True,
        ).encode()
    ).hexdigest()
    ckpt_path = None
    start_epoch, best_score, best_epoch, bad_epochs, finished = 0, math.inf, -1, 0, False
    best_state, log_rows = _clone_state(model), []
    if checkpoint_dir is not None:
        checkpoint_dir = make_dirs(checkpoint_dir)
        ckpt_path = checkpoint_dir / CHECKPOINT_NAME
        ckpt = _load_checkpoint(ckpt_path, fingerprint)
        if ckpt is not None:
            model.load_state_dict(ckpt["model"])
            optimiser.load_state_dict(ckpt["optimiser"])
            scheduler.load_state_dict(ckpt["scheduler"])
            rng.bit_generator.state = json.loads(ckpt["rng_state"])
            start_epoch, best_score, best_epoch = ckpt["epoch"], ckpt["best_score"], ckpt["best_epoch"]
            bad_epochs, finished, best_state = ckpt["bad_epochs"], ckpt["finished"], ckpt["best_state"]
            log_rows = list(ckpt["log"])

    n, bs = len(train), config.batch_size
    noisy_mask = _noisy_rows(n, bs, config.noisy_share) if robust else np.zeros(n, dtype=bool)
    noisy = np.flatnonzero(noisy_mask)
    cep_input = takes_cep(arch)
    for epoch in range(start_epoch, 0 if finished else config.epochs):
        t0 = time.perf_counter()
        lr = optimiser.param_groups[0]["lr"]
        perm = rng.permutation(n)
        gu = train.gu_m[perm]
        flags = noisy_mask.astype(np.float64)
        if len(noisy) and cep_input:
            # every noisy row its own CEP, uniform in (0, cep_max_m], and the map is told it
            steps = max(1, round(config.cep_max_m / CEP_STEP_M))
            ceps = rng.integers(1, steps + 1, size=len(noisy)) * (config.cep_max_m / steps)
            for cep in np.unique(ceps):
                rows = noisy[ceps == cep]
                gu[rows] = train.reported(perm[rows], float(cep), config.convention, rng)
                flags[rows] = error_input_value(arch, config.kind, float(cep), config.convention)
        elif len(noisy):
            gu[noisy_mask] = train.reported(perm[noisy_mask], config.cep_m, config.convention, rng)
        # a row's inputs depend on that row alone: the exact rows' are computed once, the noisy ones anew
        x, base = train_clean[0][perm], train_clean[1][perm]
        if len(noisy):
            x[noisy], base[noisy] = train.inputs(gu[noisy], flags[noisy], perm[noisy])
        x = torch.from_numpy(arch.augment(x, rng))
        labels = torch.from_numpy(((train.gain_db[perm] - base - mean) / std).astype(np.float32))
        index, proj_input = train.index[perm], train.stack

        model.train()
        total, count = 0.0, 0
        for start in range(0, n, bs):
            sl = slice(start, start + bs)
            if len(labels[sl]) < 2:  # BatchNorm cannot train on one row; it is a random row anyway
                continue
            pred = model.forward_rows(x[sl], model.prepare(proj_input), index[sl])
            loss = torch.nn.functional.mse_loss(pred, labels[sl])
            optimiser.zero_grad(set_to_none=True)
            loss.backward()
            optimiser.step()
            total += float(loss.detach()) * len(pred)
            count += len(pred)
        train_loss = total / max(count, 1)
        if not math.isfinite(train_loss):
            raise UserError(f"CKM training diverged (loss {train_loss} in epoch {epoch}); lower lr")

        rmse_clean = _rmse_db(model, val, val_clean, mean, std)
        rmse_noisy = _rmse_db(model, val, val_noisy, mean, std)
        score = 0.5 * (rmse_clean + rmse_noisy) if robust else rmse_clean
        scheduler.step(score)
        if score < best_score:
            best_score, best_epoch, bad_epochs, best_state = score, epoch, 0, _clone_state(model)
        else:
            bad_epochs += 1
        finished = bad_epochs >= config.patience or epoch + 1 == config.epochs
        row = {
            "epoch": epoch,
            "train_loss": train_loss,
            "train_rmse_db": math.sqrt(train_loss) * std,
            "val_rmse_clean_db": rmse_clean,
            "val_rmse_noisy_db": rmse_noisy,
            "lr": lr,
            "seconds": time.perf_counter() - t0,
        }
        log_rows.append(row)
        if ckpt_path is not None:
            _save_checkpoint(
                ckpt_path,
                {
                    "fingerprint": fingerprint,
                    "epoch": epoch + 1,
                    "model": model.state_dict(),
                    "optimiser": optimiser.state_dict(),
                    "scheduler": scheduler.state_dict(),
                    "rng_state": json.dumps(rng.bit_generator.state),
                    "best_score": best_score,
                    "best_epoch": best_epoch,
                    "bad_epochs": bad_epochs,
                    "finished": finished,
                    "best_state": best_state,
                    "log": log_rows,
                },
            )
        if on_epoch is not None:
            on_epoch(dict(row))
        if finished:
            break

    model.load_state_dict(best_state)
    model.eval()
    kriged_fit = None
    if kriged:
        labels = (train.gain_db - train_clean[1] - mean) / std
        kriged_fit = fit_kriged_field(model, train_clean[0], labels, seed=seed)
    best_row = next((r for r in log_rows if r["epoch"] == best_epoch), {})
    exact_record = None
    if exact is not None:
        exact_record = {k: exact.training[k] for k in ("epochs_run", "best_epoch", "val_rmse_clean_db")}
    training = {
        "config": config.record(),
        "seed": seed,
        "epochs_run": len(log_rows),
        "best_epoch": best_epoch,
        "monitor": "mean of val_rmse_clean_db and val_rmse_noisy_db" if robust else "val_rmse_clean_db",
        "val_rmse_clean_db": best_row.get("val_rmse_clean_db"),
        "val_rmse_noisy_db": best_row.get("val_rmse_noisy_db"),
        "kriged_field": kriged_fit,
        "exact_part": exact_record,
        "n_train": len(train),
        "n_val": len(val),
        "init_from": None
        if init_from is None
        else {"data_hash": init_from.data_hash, "scene_ids": list(init_from.scene_ids), "weights": init_hash},
    }
    prior_ids = init_from.scene_ids if init_from is not None else ()
    prior_sizes = init_from.scene_sizes_m if init_from is not None else ()
    ckm = Ckm(
        arch,
        model,
        label_mean_db=mean,
        label_std_db=std,
        kind=config.kind,
        cep_m=config.cep_m,
        convention=config.convention,
        scene_ids=[*prior_ids, *train.scene_ids, *val.scene_ids],
        scene_sizes_m=[*prior_sizes, *train.sizes, *val.sizes],
        data_hash=tables_hash,
        training=training,
        frequency_hz=frequency_hz,
    )
    if exact is not None:
        t0 = time.perf_counter()
        ckm.training["exact_part"]["choice"] = choose_exact_limit(ckm, val_df, scenes, seed=seed)
        if timings is not None:
            timings["exact_choice_s"] = time.perf_counter() - t0
    log = pd.DataFrame(log_rows, columns=[*LOG_COLUMNS, LOG_TIMING])
    return ckm, log


def _exact_of(ckm: Ckm) -> Ckm:
    """The exact-position part of a robust map as a plain map of its own (what an update starts it from)."""
    if getattr(ckm.model, "exact", None) is None:
        raise UserError(f"init_from is a {ckm.kind} CKM without an exact-position part")
    return Ckm(
        ckm.architecture.exact_network,
        ckm.model.exact,
        label_mean_db=ckm.label_mean_db,
        label_std_db=ckm.label_std_db,
        kind="plain",
        cep_m=ckm.cep_m,
        convention=ckm.convention,
        scene_ids=ckm.scene_ids,
        scene_sizes_m=ckm.scene_sizes_m,
        data_hash=ckm.data_hash,
        frequency_hz=ckm.frequency_hz,
    )


def choose_exact_limit(ckm: Ckm, val_df: pd.DataFrame, scenes: dict, *, seed: int) -> dict:
    """Set the largest query CEP its exact part serves (``field.exact_average``) from the validation users.

    At every CEP of :data:`CEP_STEP_M` steps below the map's training CEP ``cep_m``, the validation
    links get one draw of reported positions (seeded by ``seed``) and are predicted both by the exact
    part's average over the error and by the learned noisy output. The average serves every step up
    to the first one where the learned output is better with 95 % confidence (the upper end of the
    paired bootstrap interval over validation users of ``RMSE_learned - RMSE_average`` below 0,
    :func:`ckmtool.ckm.evaluation.seed_statistics`), the limit being the step before it (0: exact fixes
    only). Why this rule: the average is the plain map's own prediction smoothed by the error, so its
    errors move with the plain map's; the learned output, a network of its own, replaces it only
    where the data show it is better (docs/ckm.md, "Exact-position part"). Returns the limit and the
    table.
    """
    from ckmtool.ckm.evaluation import seed_statistics

    rng = np.random.default_rng(np.random.SeedSequence([seed, 2]))
    steps = int(math.floor(ckm.cep_m / CEP_STEP_M - 1e-9))
    ceps = [CEP_STEP_M * i for i in range(1, steps + 1)]
    groups = [(scenes[sid], part) for sid, part in val_df.groupby("scene_id", sort=True)]
    truth = np.concatenate([part["gain_db"].to_numpy(np.float64) for _, part in groups])
    users = np.concatenate([part["gu_id"].to_numpy() for _, part in groups])
    errors = {}
    for cep in ceps:
        average, learned = [], []
        for scene, part in groups:
            uav = part[UAV_COLUMNS].to_numpy(np.float64)
            rep = report_positions(
                part[GU_COLUMNS].to_numpy(np.float64), cep, ckm.convention, rng, scene.size_m
            )
            average.append(ckm._exact_average_db(uav, rep, scene, cep))
            learned.append(ckm._network_db(ckm.model, uav, rep, ckm.error_value(cep), scene))
        errors[("average", 0, cep)] = np.concatenate(average) - truth
        errors[("learned", 0, cep)] = np.concatenate(learned) - truth
    rows, limit = [], 0.0
    if ceps:
        stats = seed_statistics(
            errors,
            users,
            pair=("learned", "average"),
            rng=np.random.default_rng(np.random.SeedSequence([seed, 3])),
        ).set_index(["method", "cep_m"])
        below = True
        for cep in ceps:
            diff = stats.loc[("learned-average", cep)]
            rows.append(
                {
                    "cep_m": cep,
                    "exact_average_rmse_db": float(stats.loc[("average", cep), "rmse_db"]),
                    "learned_rmse_db": float(stats.loc[("learned", cep), "rmse_db"]),
                    "difference_users_high_db": float(diff.users_high),
                }
            )
            below = below and not diff.users_high < 0
            if below:
                limit = cep
    ckm.model.exact_max_cep_m.fill_(limit)
    return {"max_cep_m": limit, "validation": rows}


def split_by_user(
    df: pd.DataFrame, fractions=(0.8, 0.1, 0.1), *, rng: np.random.Generator
) -> tuple[pd.DataFrame, ...]:
    """Split a CKM table into parts by ground user: no ``gu_id`` appears in two parts.

    Users are shuffled with ``rng`` and cut by ``fractions`` of the *users* (row shares follow when
    users have similar row counts). Rows keep their original order within each part.
    """
    fractions = np.asarray(fractions, dtype=float)
    if (
        fractions.ndim != 1
        or len(fractions) < 1
        or np.any(fractions < 0)
        or not np.isclose(fractions.sum(), 1)
    ):
        raise UserError(f"fractions must be >= 0 and sum to 1, got {fractions.tolist()}")
    if "gu_id" not in df.columns:
        raise UserError(f"split_by_user needs a gu_id column, found {list(df.columns)}")
    users = rng.permutation(np.unique(df["gu_id"].to_numpy()))
    cuts = np.round(np.cumsum(fractions) * len(users)).astype(int)
    cuts[-1] = len(users)
    parts = np.split(users, cuts[:-1])
    gu = df["gu_id"].to_numpy()
    return tuple(df[np.isin(gu, part)] for part in parts)
