"""Which PyTorch device a training run uses: ``auto`` (CUDA when there is one), ``cpu`` or ``cuda``.

A run on the CPU is bit-reproducible (deterministic algorithms, a seeded generator: ``training.scoped``).
A run on CUDA draws its initial weights and minibatches from the same CPU generators, so it starts where
the CPU run starts, but its kernels sum in another order: its weights and metrics agree with the CPU's
to a tolerance, not bit for bit (``docs/scale.md``, "A GPU when there is one"). Bundles are always
written from CPU tensors, so a bundle trained on CUDA loads and runs on a machine without one.
"""

from __future__ import annotations

DEVICES = ("auto", "cpu", "cuda")


def resolve_device(name: str) -> str:
    """The device a run named ``name`` uses: ``"cpu"`` or ``"cuda"``.

    Parameters
    ----------
    name : str
        ``"auto"`` (CUDA if ``torch.cuda.is_available()``, else the CPU), ``"cpu"`` or ``"cuda"``
        (``"cuda:1"`` names a card).

    Raises
    ------
    ValueError
        For another name, or ``"cuda"`` on a machine where PyTorch sees no CUDA device.

    >>> resolve_device("cpu")
    'cpu'
    >>> resolve_device("tpu")
    Traceback (most recent call last):
    ...
    ValueError: device must be one of auto, cpu, cuda (or cuda:N), got 'tpu'
    """
    import torch

    base = name.split(":", 1)[0]
    if base not in DEVICES or (":" in name and (base != "cuda" or not name.split(":", 1)[1].isdigit())):
        raise ValueError(f"device must be one of {', '.join(DEVICES)} (or cuda:N), got {name!r}")
    if base == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if base == "cuda":
        if not torch.cuda.is_available():
            raise ValueError(f"device {name!r} asked for, but PyTorch sees no CUDA device on this machine "
                             f"(torch {torch.__version__}, CUDA build: {torch.version.cuda or 'none'}); "
                             "use --device cpu or auto")
        index = int(name.split(":", 1)[1]) if ":" in name else 0
        if index >= torch.cuda.device_count():
            raise ValueError(f"device {name!r}: this machine has {torch.cuda.device_count()} CUDA device(s)")
        return name
    return "cpu"


def device_for_config(name: str) -> str:
    """:func:`resolve_device` for a training config: a bad or missing device is the user's
    (``training.errors.UsageError``, exit 2 on the command line)."""
    from training.errors import UsageError

    try:
        return resolve_device(name)
    except ValueError as exc:
        raise UsageError(str(exc)) from None


def device_label(device: str) -> str:
    """A human name of ``device`` for reports: ``"cpu"`` or the card's name, e.g. ``"cuda (NVIDIA H100)"``."""
    import torch

    if device.startswith("cuda"):
        return f"{device} ({torch.cuda.get_device_name(torch.device(device))})"
    return "cpu"
