"""``acq twin-calibrate``: fit the twin's constants to a lab's sessions by least squares.

The residuals are the measured F_rms per feature window and the labelled dT per IR frame less the model's
(``acq.calibrate.model``), each trace type divided by its own residual RMS (a first pass with the traces'
spread, then one reweighted pass), so force and heat weigh by their noise. Constants are fitted as
logarithms (all positive); the 95 % intervals come from the Jacobian at the optimum and the residual
variance, cov = s^2 (J^T J)^-1, mapped back through exp. The force noise is fitted apart: the mean
per-channel variance of the force with the tool in air before each cut (its least-squares estimate).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
from scipy.optimize import least_squares

from schemas.errors import DataError, UsageError
from twin.response import PlantConstants

from ..specimen_file import SpecimenFile
from .data import SessionTrace, load_trace
from .model import LINEAR, PARAMS, Base, free_params, simulate

#: two-sided 95 % normal quantile
Z95 = 1.959963984540054


@dataclass(frozen=True)
class CalibrateConfig:
    """One ``acq twin-calibrate``: session folders in, a specimen file (and a plot) out.

    ``base``: a specimen file whose values the fit starts from and keeps (a lab's measured geometry);
    ``fit_wear``: fit the burr-wear gain when the sessions' burr wears; ``fit_w_fast``: fit the fast-lag
    weight too; ``plot``: the PNG of measured against calibrated traces (None: none).
    """

    sessions: tuple[Path, ...]
    out: Path
    base: Path | None = None
    plot: Path | None = None
    fit_wear: bool = True
    fit_w_fast: bool = False
    overwrite: bool = False

    def __post_init__(self) -> None:
        if not self.sessions:
            raise UsageError("give at least one session folder")
        for s in self.sessions:
            if not (Path(s) / "session.json").is_file():
                raise UsageError(f"{s}: not a session folder (no session.json)")
        if Path(self.out).exists() and not self.overwrite:
            raise UsageError(f"{self.out} exists (use --overwrite to replace it)")


@dataclass(frozen=True)
class Estimate:
    name: str
    value: float
    lo: float
    hi: float
    unit: str


@dataclass
class CalibrationResult:
    """The fit: estimates with 95 % intervals, R^2 of each trace type, the file written, the traces."""

    estimates: list[Estimate]
    r2_force: float
    r2_dT: float
    specimen_file: SpecimenFile
    traces: list[SessionTrace]
    model: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)

    def value(self, name: str) -> float:
        return next(e.value for e in self.estimates if e.name == name)


def r_squared(measured: np.ndarray, model: np.ndarray) -> float:
    """1 - SS_res / SS_tot of a trace (nan when it has no spread)."""
    y, f = np.asarray(measured, float), np.asarray(model, float)
    ss = float(np.sum((y - y.mean()) ** 2))
    return float(1.0 - np.sum((y - f) ** 2) / ss) if ss > 0 else float("nan")


def _base(cfg: CalibrateConfig, traces: list[SessionTrace]) -> Base:
    ids = sorted({t.specimen_id for t in traces})
    if len(ids) != 1:
        raise UsageError(f"the sessions are of several specimens ({', '.join(ids)}); calibrate one at a time")
    if cfg.base is None:
        return Base(ids[0], {}, PlantConstants())
    sf = SpecimenFile.load(cfg.base)
    if sf.specimen_id != ids[0]:
        raise UsageError(f"--base {cfg.base} is of {sf.specimen_id!r}, the sessions of {ids[0]!r}")
    prof = sf.twin
    return Base(ids[0], dict(sf.specimen), sf.plant_constants(), float(prof.get("wear_gain", 0.30)),
                float(prof.get("wear_scale_mm3", 1500.0)))


def _noise(traces: list[SessionTrace], base: Base) -> tuple[tuple[float, ...], list[Estimate]]:
    """Force noise RMS per channel [N] from the air windows, with 95 % intervals over sessions."""
    var = np.array([t.air_noise_var for t in traces if t.air_noise_var is not None])
    if len(var) == 0:
        return base.constants.force_noise_n, []
    mean = var.mean(axis=0)
    half = Z95 * (var.std(axis=0, ddof=1) / np.sqrt(len(var)) if len(var) > 1 else mean * 0.0)
    rms = tuple(float(v) for v in np.sqrt(mean))
    est = [Estimate(f"force_noise_{c}_n", r, float(np.sqrt(max(m - h, 0.0))), float(np.sqrt(m + h)), "N")
           for c, r, m, h in zip("xyz", rms, mean, half)]
    return rms, est


def to_values(x: np.ndarray, names: list[str]) -> dict[str, float]:
    """Fit variables -> constants: exp(x), or x itself for the ``LINEAR`` ones."""
    return {n: float(v if n in LINEAR else np.exp(v)) for n, v in zip(names, x)}


def _residuals(x, names, traces, kins, base, scale) -> np.ndarray:
    values = to_values(x, names)
    parts_f, parts_t = [], []
    for tr, kin in zip(traces, kins):
        f, d = simulate(tr, kin, base, values)
        parts_f.append(f - tr.f_rms)
        parts_t.append(d - tr.dT)
    return np.concatenate([np.concatenate(parts_f) / scale[0], np.concatenate(parts_t) / scale[1]])


def fit(cfg: CalibrateConfig, traces: list[SessionTrace] | None = None) -> CalibrationResult:
    """Fit the constants to the sessions (``traces``: already loaded, else read from ``cfg.sessions``)."""
    traces = traces if traces is not None else [load_trace(p) for p in cfg.sessions]
    base = _base(cfg, traces)
    noise, noise_est = _noise(traces, base)
    base = replace(base, constants=replace(base.constants, force_noise_n=noise))
    kins = [t.replay(base.specimen(t.transect, {})) for t in traces]
    if sum(len(t.dT) for t in traces) < 10:
        raise DataError("the sessions have fewer than 10 good IR labels: the heat constants cannot be fitted")
    names = free_params(traces, kins, cfg.fit_wear, cfg.fit_w_fast)
    x0 = np.array([base.start(n) if n in LINEAR else np.log(base.start(n)) for n in names])
    f_all, t_all = np.concatenate([t.f_rms for t in traces]), np.concatenate([t.dT for t in traces])
    scale = np.array([max(float(np.std(f_all)), 1e-6), max(float(np.std(t_all)), 1e-6)])
    args = (names, traces, kins, base)
    sol = least_squares(_residuals, x0, args=(*args, scale), x_scale=1.0, method="trf")
    n_f = len(f_all)
    r = sol.fun * np.repeat(scale, [n_f, len(t_all)])
    scale = np.array([max(float(np.sqrt(np.mean(r[:n_f] ** 2))), 1e-9), max(float(np.sqrt(np.mean(r[n_f:] ** 2))), 1e-9)])
    sol = least_squares(_residuals, sol.x, args=(*args, scale), method="trf")
    estimates = _intervals(sol, names) + noise_est
    values = to_values(sol.x, names)
    model = [simulate(t, k, base, values) for t, k in zip(traces, kins)]
    r2_f = r_squared(f_all, np.concatenate([m[0] for m in model]))
    r2_t = r_squared(t_all, np.concatenate([m[1] for m in model]))
    sf = _specimen_file(base, values, noise)
    return CalibrationResult(estimates, r2_f, r2_t, sf, traces, model)


def _intervals(sol, names: list[str]) -> list[Estimate]:
    j = sol.jac
    dof = max(len(sol.fun) - len(names), 1)
    s2 = float(np.sum(sol.fun**2)) / dof
    try:
        cov = s2 * np.linalg.inv(j.T @ j)
        sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    except np.linalg.LinAlgError:
        sd = np.full(len(names), np.inf)
    out = []
    for n, x, s in zip(names, sol.x, sd):
        f = (lambda v: v) if n in LINEAR else np.exp
        out.append(Estimate(n, float(f(x)), float(f(x - Z95 * s)), float(f(x + Z95 * s)), PARAMS[n][1]))
    return out


def _specimen_file(base: Base, values: dict[str, float], noise: tuple[float, ...]) -> SpecimenFile:
    spec = dict(base.overrides)
    twin: dict = {}
    for k, v in values.items():
        if PARAMS[k][0] != "fit":
            (spec if PARAMS[k][0] == "specimen" else twin)[k] = float(v)
    twin["force_noise_n"] = [float(v) for v in noise]
    if "wear_gain" in twin or base.wear_scale_mm3 != 1500.0:
        twin.setdefault("wear_gain", base.wear_gain)
        twin["wear_scale_mm3"] = base.wear_scale_mm3
    return SpecimenFile(base.specimen_id, spec, twin)


def report_lines(res: CalibrationResult) -> list[str]:
    """The fit as text: one line per constant (value, 95 % interval, unit), then the R^2 of both traces."""
    lines = [f"{'constant':<24} {'value':>11} {'95 % interval':>26}  unit"]
    for e in res.estimates:
        lines.append(f"{e.name:<24} {e.value:>11.5g} [{e.lo:>11.5g}, {e.hi:>11.5g}]  {e.unit}")
    n_f = sum(len(t.f_rms) for t in res.traces)
    n_t = sum(len(t.dT) for t in res.traces)
    n_out = sum(t.labels_left_out for t in res.traces)
    lines.append(f"R^2 force (F_rms, {n_f} windows) {res.r2_force:.4f}; R^2 dT ({n_t} labels) {res.r2_dT:.4f}; "
                 f"{len(res.traces)} sessions; {n_out} labels taken as the burr left the bone left out")
    return lines


def run(cfg: CalibrateConfig) -> CalibrationResult:
    """Fit, write the specimen file (with the fit as a comment header) and the plot."""
    res = fit(cfg)
    header = "written by acq twin-calibrate from " + ", ".join(t.session_id for t in res.traces)
    res.specimen_file.save(cfg.out, header="\n".join([header, *report_lines(res)]))
    if cfg.plot is not None:
        from .plot import plot_fit

        plot_fit(res, cfg.plot)
    return res
