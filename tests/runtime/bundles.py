"""Small real bundles for the runtime tests: twin line cuts -> dataset -> observer -> policy.

The same chain as ``acq record`` -> ``features build`` -> ``train observer`` -> ``train policy``, with few
sessions, epochs and steps so a test session builds them in well under a minute.
"""

from __future__ import annotations

from pathlib import Path

#: (specimen, v_f mm/s, n rpm, a_p mm, schedule [(t_s, v_f, n, a_p)]) of the training cuts
DEFAULT_CUTS = (
    ("rib-01", 4.0, 15000.0, 1.5, ((4.0, 2.0, 25000.0, 1.0),)),
    ("rib-03", 2.0, 25000.0, 0.5, ((5.0, 5.0, 20000.0, 1.5),)),
    ("rib-04", 3.0, 30000.0, 1.0, ((3.5, 1.0, 15000.0, 0.5), (7.0, 4.0, 25000.0, 1.5))),
)


def make_bundles(root: Path, cuts=DEFAULT_CUTS, epochs: int = 3, steps: int = 200, history: int = 16,
                 small: bool = True, seed: int = 0) -> tuple[Path, Path, Path]:
    """Record ``cuts`` on the twin, build a dataset and train both bundles under ``root``.

    Returns
    -------
    observer, policy, dataset : Path
        The observer and policy bundle folders and the dataset folder.
    """
    from acq.recorder import RecordConfig, ScheduleStep, record
    from features.build import BuildConfig, build_dataset
    from training.observer.train import ObserverConfig
    from training.observer.train import run as run_observer
    from training.policy.train import PolicyConfig
    from training.policy.train import run as run_policy

    root = Path(root)
    sessions = root / "sessions"
    for i, (spec, v_f, n, a_p, sched) in enumerate(cuts):
        record(RecordConfig(out=sessions, specimen=spec, v_f=v_f, n=n, a_p=a_p, seed=100 + i + seed,
                            session_id=f"train-{i:02d}-{spec}",
                            schedule=tuple(ScheduleStep(*s) for s in sched)))
    ds = root / "dataset"
    build_dataset(BuildConfig(sessions=sessions, out=ds))
    obs, pol = root / "observer", root / "policy"
    okw = dict(conv_channels=8, lstm_hidden=12, batch_size=128, patience=3) if small else {}
    run_observer(ObserverConfig(dataset=str(ds), out=str(obs), epochs=epochs, history=history, seed=seed,
                                dropout=0.0, write_report=False, threads=1, **okw))
    pkw = dict(hidden=(32, 32), batch_size=128, classifier_epochs=20, kmeans_restarts=2) if small else {}
    run_policy(PolicyConfig(dataset=str(ds), observer=str(obs), out=str(pol), steps=steps, seed=seed, threads=1,
                            log_every=max(1, steps // 4), **pkw))
    return obs, pol, ds
