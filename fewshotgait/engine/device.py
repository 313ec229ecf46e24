"""Where a run computes: run.device, `--device auto|cpu|cuda` (docs/PERFORMANCE.md, "GPU").

"auto" (the default) takes CUDA when torch.cuda.is_available(), else the CPU. The configuration holds
the resolved name, never "auto": the manifest says which device made the records, and a CPU run hashes
as it did before the setting existed (harness/config.py LATER_KEYS, neutral "cpu").

On CUDA, `scope` makes a run reproducible on that GPU and close to the CPU: deterministic kernels
only (torch.use_deterministic_algorithms, strict: an operation without a deterministic CUDA kernel
raises, except the ones util.determinism.NONDETERMINISTIC names, each with its reason; the cuBLAS
workspace it needs is set when the package is imported, before CUDA can start) and IEEE float32 in
matrix products and convolutions (no TF32, which keeps only 10 mantissa bits). On the CPU it changes
nothing.
"""
from __future__ import annotations

import os
from contextlib import contextmanager

import torch

from fewshotgait.errors import ConfigError

DEVICES = ("auto", "cpu", "cuda")


def resolve(name: str) -> str:
    """"cpu" or "cuda" for a run.device value; bad input (or cuda without a GPU) is a ConfigError."""
    if name not in DEVICES:
        raise ConfigError(f"run.device: expected one of {', '.join(DEVICES)}, got {name!r}")
    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if name == "cuda" and not torch.cuda.is_available():
        build = f"torch {torch.__version__}" + ("" if torch.version.cuda else ", a build without CUDA")
        raise ConfigError(f"run.device = cuda, but no CUDA GPU is available ({build}); use --device cpu or auto"
                          " (README: installing a CUDA build of torch)")
    return name


def thread_count(setting) -> int:
    """torch's intra-op thread count that a run.threads value asks for ("auto": this process's own)."""
    return torch.get_num_threads() if setting == "auto" else int(setting)


@contextmanager
def threads(setting):
    """run.threads for the duration (the process's count restored after): what the driver computes with,
    as every worker of every executor does (harness.executors.compute_environment)."""
    before = torch.get_num_threads()
    count = thread_count(setting)
    if count != before:
        torch.set_num_threads(count)
    try:
        yield
    finally:
        if torch.get_num_threads() != before:
            torch.set_num_threads(before)


def describe(name: str) -> str:
    """The device in words for the manifest and the progress line, e.g. 'cuda (NVIDIA H100 80GB HBM3)'."""
    if name == "cuda" and torch.cuda.is_available():
        return f"cuda ({torch.cuda.get_device_name()})"
    return name


def on_device(tensors: dict, device) -> dict:
    """The same name -> tensor mapping with every tensor on `device` (unchanged ones are not copied)."""
    return {k: v.to(device) for k, v in tensors.items()}


def _float32_flags() -> list[tuple[object, str, object]]:
    """(owner, attribute, IEEE value) of the TF32 switches: the fp32_precision API where torch has it
    (mixing it with the older allow_tf32 flags is refused), else allow_tf32."""
    conv, matmul = torch.backends.cudnn, torch.backends.cuda.matmul
    if hasattr(getattr(conv, "conv", None), "fp32_precision"):
        return [(conv.conv, "fp32_precision", "ieee"), (matmul, "fp32_precision", "ieee")]
    return [(conv, "allow_tf32", False), (matmul, "allow_tf32", False)]


@contextmanager
def scope(name: str):
    """The context a run's computation executes in on `name` ("cpu": nothing changes)."""
    if name != "cuda":
        yield
        return
    # cuBLAS is deterministic only with a fixed workspace, read when it starts: fewshotgait/__init__.py
    # sets it at import. A CUDA context started before that without it cannot be made deterministic.
    if os.environ.get("CUBLAS_WORKSPACE_CONFIG") not in (":4096:8", ":16:8"):
        raise ConfigError("run.device = cuda needs CUBLAS_WORKSPACE_CONFIG=:4096:8 (or :16:8) for deterministic"
                          f" cuBLAS; it is {os.environ.get('CUBLAS_WORKSPACE_CONFIG')!r}")
    saved = (torch.are_deterministic_algorithms_enabled(), torch.is_deterministic_algorithms_warn_only_enabled())
    flags = _float32_flags()
    before = [getattr(owner, attribute) for owner, attribute, _ in flags]
    # Strict: the named exceptions (util.determinism.NONDETERMINISTIC) relax it around their own call only.
    torch.use_deterministic_algorithms(True)
    for owner, attribute, value in flags:
        setattr(owner, attribute, value)
    try:
        yield
    finally:
        torch.use_deterministic_algorithms(saved[0], warn_only=saved[1])
        for (owner, attribute, _), value in zip(flags, before):
            setattr(owner, attribute, value)
