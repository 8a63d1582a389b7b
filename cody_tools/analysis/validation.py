"""Cases with a known answer for the history gain, built from a real encoder's rollouts.

The point mass of the tests has a latent that is linear in the state; a pixel encoder does not.
Each case here is an input whose missing information is known by construction, measured on the
rollouts of a real task with ``markov.measure`` (its state-anchored history gain):

- the true state: nothing is missing, so its gain must be about 0;
- the positions alone: the velocities are missing, and the past positions give them back;
- an encoder's latent, and the same encoder fed stacks that repeat the current frame (the
  frame differences, its only view of the velocities, are gone);
- the latent with the true velocities (or the whole state) appended: nothing about the velocity
  is missing any more;
- any of these with dimensions appended that nothing predicts (noise drawn anew on every row):
  the gain must not move.

``CLAIMS`` says what the missing information implies about the gains; ``check_claims`` says
which of them a table of gains satisfies. docs/metrics.md ("Validation on a pixel encoder") has
the measured tables and the script that makes them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .markov import MarkovData, measure
from .rollouts import Rollouts, encode_rollouts

STATE, POSITIONS = "true state", "positions only"
LATENT, FROZEN = "latent", "latent, frame repeated"
LATENT_VELOCITY, LATENT_STATE = "latent + true velocity", "latent + true state"
NOISE = " + noise"
NOISE_DIMS = 20


@dataclass(frozen=True)
class Claim:
    """``a`` gains more than ``b`` by more than ``margin`` (``relation`` '>'), or the two gains are
    within ``margin`` of each other (``relation`` '='); ``b`` None stands for a gain of 0."""

    a: str
    relation: str
    b: str | None
    margin: float
    why: str

    def holds(self, gains: dict[str, float]) -> bool:
        other = 0.0 if self.b is None else gains[self.b]
        if self.relation == ">":
            return gains[self.a] - other > self.margin
        return abs(gains[self.a] - other) <= self.margin

    def describe(self) -> str:
        other = "0" if self.b is None else self.b
        sign = ">" if self.relation == ">" else "≈"
        tol = f" + {self.margin:g}" if self.relation == ">" else f" (within {self.margin:g})"
        return f"gain({self.a}) {sign} {'gain(' + other + ')' if self.b else other}{tol}"


# what the missing information implies. Margins are in the gain's units (next-state error, each
# target dimension's training variance). The tolerances of the '=' claims are the scatter of the
# MLP's gain on inputs that miss nothing and of what 20 noise dimensions move it by, over three
# splits of 30 cartpole episodes (up to 0.02); the '>' margins are far below the contrasts they test
# (0.2-0.4 for positions only, 0.04-0.28 for the repeated frame)
CLAIMS = (
    Claim(STATE, "=", None, 0.01, "nothing is missing from the true state"),
    Claim(STATE + NOISE, "=", STATE, 0.01, "noise dimensions hold nothing"),
    Claim(POSITIONS, ">", STATE, 0.05, "the velocities are missing, the past positions hold them"),
    Claim(POSITIONS, ">", LATENT, 0.05, "the latent sees three frames, so some velocity; positions only: none"),
    Claim(FROZEN, ">", LATENT, 0.02, "repeating the frame removes the encoder's view of the velocities"),
    Claim(LATENT_VELOCITY, "=", None, 0.025, "with the true velocity appended no velocity is missing"),
    Claim(LATENT_STATE, "=", None, 0.01, "nothing is missing once the true state is appended"),
    Claim(LATENT + NOISE, "=", LATENT, 0.02, "noise dimensions hold nothing"),
)


def repeated_frame_observations(rollouts: Rollouts, frame_stack: int, rows: np.ndarray) -> np.ndarray:
    """Stacked observations (N, 3k, H, W) of ``rows`` that hold the current frame k times: what
    the encoder sees at an episode's first step, so in its training distribution, but with no
    frame difference to read a velocity from."""
    return np.concatenate([rollouts.frames[rows]] * frame_stack, axis=1)


def repeated_frame_latents(rollouts: Rollouts, enc) -> np.ndarray:
    """The latents of an encoder (an ``EncoderSource``) fed ``repeated_frame_observations``,
    encoded as ``encode_rollouts`` encodes (one episode per batch, torch on one thread)."""
    return encode_rollouts(rollouts, enc, stack=repeated_frame_observations)


def validation_cases(state: np.ndarray, position_dims: int, latent: np.ndarray, frozen: np.ndarray | None = None,
                     *, noise_dims: int = NOISE_DIMS, seed: int = 0) -> dict[str, np.ndarray]:
    """name -> input of every case, rows aligned with ``state``.

    Args:
        state: (N, m) the physics state as the pixels show it, positions first (hinges as cos, sin).
        position_dims: how many leading columns of ``state`` are positions.
        latent: (N, d) an encoder's latent of the rollouts' observations.
        frozen: (N, d) the same encoder's latent of stacks repeating the current frame (omitted: no case).
        noise_dims: standard normal columns, drawn anew on every row, of the noise cases.
        seed: seed of the noise.
    """
    rng = np.random.default_rng(seed)
    state = np.asarray(state, dtype=np.float64)
    latent = np.asarray(latent, dtype=np.float64)

    def noisy(x: np.ndarray) -> np.ndarray:
        return np.concatenate([x, rng.standard_normal((len(x), noise_dims))], axis=1)

    cases = {STATE: state, STATE + NOISE: noisy(state), POSITIONS: state[:, :position_dims], LATENT: latent,
             LATENT_VELOCITY: np.concatenate([latent, state[:, position_dims:]], axis=1),
             LATENT_STATE: np.concatenate([latent, state], axis=1), LATENT + NOISE: noisy(latent)}
    if frozen is not None:
        cases[FROZEN] = np.asarray(frozen, dtype=np.float64)
    return cases


def history_gains(cases: dict[str, np.ndarray], data: MarkovData, *, history: int = 4, model: str = "ridge",
                  seed: int = 0, trim: float = 0.0) -> dict[str, float]:
    """name -> state-anchored history gain at ``history`` of every case, on one episode split
    (``seed``), through ``measure``'s public figures: the plain mean over episodes by default
    (what docs/results/markov-cartpole/validation/gains.json holds), the trimmed mean with ``trim``."""
    m = measure(cases, data, histories=(history,), model=model, seed=seed, splits=1, references=False, trim=trim)
    return {name: m.rows[name][f"history_gain_h{history}"].value for name in cases}


def check_claims(gains: dict[str, float], claims: tuple[Claim, ...] = CLAIMS) -> dict[Claim, bool]:
    """Which claims these gains satisfy (claims naming a case that is not in ``gains`` are left out)."""
    return {c: c.holds(gains) for c in claims if c.a in gains and (c.b is None or c.b in gains)}


__all__ = ["CLAIMS", "Claim", "check_claims", "history_gains", "repeated_frame_latents",
           "repeated_frame_observations", "validation_cases"]
