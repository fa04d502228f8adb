"""Where batches run: this process (local) or Ray tasks; each engine yields
(batch, results, info) or (batch, None, error)."""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Iterator

from .. import config as cfg, runtime
from ..config import ConfigError
from ..simulation import SimulationError
from .batches import Batch, run_batch
from .spec import CRASH_ENV, CRASH_MARKER_ENV


# --- engines: each yields (batch, results, info) or (batch, None, error) ---------

def local(batches, want_series, arch, precision, seed, progress) -> Iterator[tuple]:
    runtime.init(arch, precision, seed=seed)
    for bt in batches:
        scs = padded(bt)
        done = progress.done
        try:
            res, info = run_batch(scs, len(bt.members), want_series,
                                  on_progress=lambda k, d=done: progress.show(d + k))
        except (SimulationError, ConfigError) as e:
            yield bt, None, str(e)
            continue
        yield bt, res, info


def padded(bt: Batch) -> list[cfg.Scenario]:
    scs = [m.scenario for m in bt.members]
    return scs + [scs[-1]] * (bt.size - len(scs))


def _ray_task(scenarios, n_real, member_ids, want_series, arch, precision, seed):
    """One batch in a Ray worker; Taichi starts once per worker process."""
    crash = os.environ.get(CRASH_ENV)
    if crash and crash in member_ids:
        marker = os.environ.get(CRASH_MARKER_ENV)
        if not marker or not os.path.exists(marker):
            if marker:
                Path(marker).write_text(f"worker {os.getpid()} crashed on batch with {crash}\n")
            os._exit(1)
    if "TI_CPU_MAX_NUM_THREADS" not in os.environ:
        import ray

        n = ray.get_runtime_context().get_assigned_resources().get("CPU", 1)
        os.environ["TI_CPU_MAX_NUM_THREADS"] = str(max(1, int(n)))

    runtime.init(arch, precision, seed=seed)
    return run_batch(scenarios, n_real, want_series)


def ray(batches, want_series, arch, precision, seed, address, workers, quiet) -> Iterator[tuple]:
    try:
        import ray
    except ImportError:
        raise ConfigError("--engine ray needs Ray: pip install 'taichi-mas[ray]' (or 'ray>=2.9'), "
                          "or use --engine local") from None
    started = False
    if not ray.is_initialized():
        kw = dict(include_dashboard=False, log_to_driver=not quiet,
                  logging_level=logging.WARNING if quiet else logging.INFO)
        fwd = {k: os.environ[k] for k in (CRASH_ENV, CRASH_MARKER_ENV) if k in os.environ}
        if fwd:
            kw["runtime_env"] = {"env_vars": fwd}
        if address:
            try:
                ray.init(address=address, **kw)
            except (ConnectionError, RuntimeError) as e:
                raise ConfigError(f"--address {address}: cannot connect to a Ray cluster there ({e}); check "
                                  "`ray status` on the head node, or drop --address to start a local "
                                  "instance") from None
        else:
            ray.init(num_cpus=workers, **kw)
        started = True
    try:
        gpu = (arch or os.environ.get("TI_ARCH") or "cpu") != "cpu"
        task = ray.remote(_ray_task).options(max_retries=1, retry_exceptions=False,
                                             num_cpus=0 if gpu else 1, num_gpus=1 if gpu else 0)
        pending = {}
        for bt in batches:
            ref = task.remote(padded(bt), len(bt.members), [m.id for m in bt.members], want_series,
                              arch, precision, seed)
            pending[ref] = bt
        while pending:
            done, _ = ray.wait(list(pending), num_returns=1)
            for ref in done:
                bt = pending.pop(ref)
                try:
                    res, info = ray.get(ref)
                except ray.exceptions.RayError as e:
                    cause = getattr(e, "cause", None)  # a RayTaskError wraps the task's own exception
                    msg = f"{type(cause).__name__}: {cause}" if cause is not None else \
                        f"{type(e).__name__}: {str(e).strip().splitlines()[-1]}"
                    yield bt, None, msg
                    continue
                yield bt, res, info
    finally:
        if started:
            ray.shutdown()
