"""Stable-Baselines3 integration: :class:`VerifyCallback` verifies the policy every N steps of
``learn`` and logs each property's violation-rate bracket (see :mod:`nnverify.training`).

    from nnverify.sb3 import VerifyCallback
    model.learn(100_000, callback=VerifyCallback("props.yaml", every=10_000, save_dir="checkpoints"))

Importing this module imports Stable-Baselines3; the rest of nnverify does not need it.
"""

from __future__ import annotations

from pathlib import Path

from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import unwrap_vec_normalize

from nnverify.search.engine import VerifyOptions
from nnverify.training import DEFAULT_OPTIONS, verify_checkpoint


class VerifyCallback(BaseCallback):
    """Every ``every`` environment steps (and at the end of training), verify the current policy on
    ``properties`` and record the brackets with SB3's logger (``verify/<property>/lower`` ...; they
    reach TensorBoard and CSV at the next dump). With ``save_dir``, each check saves the model
    (``step_<n>.zip``) beside its JSON report (``step_<n>/report.json``). ``history`` keeps
    ``(num_timesteps, report)`` for every check. When the training environment is wrapped in a
    ``VecNormalize``, its current statistics are put in front of the policy (properties are on raw
    observations)."""

    def __init__(self, properties, every: int = 10_000, options: VerifyOptions | None = None,
                 save_dir=None, prefix: str = "verify", verbose: int = 0):
        super().__init__(verbose)
        if every < 1:
            raise ValueError(f"every must be >= 1 step, got {every}")
        self.properties, self.every, self.options = properties, every, options or DEFAULT_OPTIONS
        self.save_dir, self.prefix = save_dir, prefix
        self.history = []
        self._last = 0  # num_timesteps at the last check

    def _on_step(self) -> bool:
        if self.num_timesteps - self._last >= self.every:
            self.check()
        return True

    def _on_training_end(self) -> None:
        if not self.history or self.history[-1][0] != self.num_timesteps:
            self.check()

    def check(self):
        """Verify the policy now; the report."""
        step = self.num_timesteps
        folder = None
        if self.save_dir is not None:
            folder = Path(self.save_dir) / f"step_{step}"
            self.model.save(str(Path(self.save_dir) / f"step_{step}.zip"))
        normalize = unwrap_vec_normalize(self.training_env) if self.training_env is not None else None
        report = verify_checkpoint(self.model, self.properties, self.options, record=self.logger.record,
                                   prefix=self.prefix, save_to=folder, normalize=normalize)
        self.history.append((step, report))
        self._last = step
        if self.verbose:
            for r in report.results:
                rate = r.violation_rate
                print(f"[nnverify] step {step}: {r.name} {r.status.value} [{rate.lower:.4g}, {rate.upper:.4g}]")
        return report
