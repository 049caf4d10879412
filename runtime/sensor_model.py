"""The sensor model (1) as arrays: p(Z, X, λ) = p(Z | X, λ) p(X) p(λ), one table per sensor.

Shared by the world (which samples z) and the coordinator (which fuses z and computes V).
"""

from __future__ import annotations

import dataclasses

import numpy as np

from hysense.runtime.sections import SensorModelCfg

SENSORS = ("wide", "accurate")


@dataclasses.dataclass(frozen=True)
class SensorModel:
    classes: tuple[str, ...]
    conditions: tuple[str, ...]
    prior: np.ndarray  # (K,) p(X)
    cond_prior: np.ndarray  # (L,) p(λ)
    tables: dict[str, np.ndarray]  # sensor -> (L, K, M) p(z | x, λ)

    @classmethod
    def from_cfg(cls, cfg: SensorModelCfg) -> SensorModel:
        tables = {s: np.asarray(getattr(cfg, s), dtype=float) for s in SENSORS}
        for t in tables.values():
            t.setflags(write=False)
        prior = np.asarray(cfg.prior, dtype=float)
        cond = np.asarray(cfg.condition_prior, dtype=float)
        prior.setflags(write=False)
        cond.setflags(write=False)
        return cls(tuple(cfg.classes), tuple(cfg.conditions), prior, cond, tables)

    @property
    def n_classes(self) -> int:
        return len(self.classes)

    @property
    def n_conditions(self) -> int:
        return len(self.conditions)

    @property
    def n_outcomes(self) -> int:
        return int(self.tables["accurate"].shape[-1])

    def table(self, sensor: str) -> np.ndarray:
        """(L, K, M) array of p(z | x, λ) for ``sensor``; KeyError for an unknown sensor."""
        return self.tables[sensor]

    def likelihood(self, sensor: str, condition: int, z: int) -> np.ndarray:
        """(K,) p(z | x, λ=condition) over x."""
        return self.tables[sensor][condition, :, z]
