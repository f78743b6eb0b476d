"""
Building and loading the C++ extension behind the fused training kernels: once per machine, with PyTorch's public
extension API, into a build folder of our own, under an OS lock that dies with the process that holds it.
"""

import contextlib
import functools
import hashlib
import os
import platform
import sys
import sysconfig
from collections.abc import Iterator
from pathlib import Path
from types import ModuleType

import torch as th

# The extension: the rollout steps, the frozen critic's passes and the module binding them (kernels.h declares them)
SOURCE_DIR = Path(__file__).parent / "csrc"
SOURCES = [SOURCE_DIR / name for name in ("gru_rollout_cpu.cpp", "frozen_mlp_cpu.cpp", "module.cpp")]


def _cpu_key() -> str:
    # Compiled with -march=native: a build cached in a home directory shared by machines with other CPUs
    # (a cluster) must not be loaded there, so the extension's name carries the CPU's identity
    try:
        with open("/proc/cpuinfo") as f:
            ident = "".join(line for line in f if line.startswith(("flags", "model name")))
    except OSError:
        ident = platform.processor()
    return hashlib.sha1(f"{platform.machine()} {ident}".encode()).hexdigest()[:10]


def _source_files() -> list[Path]:
    """:return: Every file the build reads from the package: the sources and the headers they include"""
    return sorted(path for path in SOURCE_DIR.iterdir() if path.suffix in (".cpp", ".h"))


def _source_key() -> str:
    # The build is named by what it compiles, not by where the package lies: two installs of one version share it,
    # and two versions never overwrite each other's
    digest = hashlib.sha1()
    for path in _source_files():
        digest.update(path.name.encode() + b"\0" + path.read_bytes() + b"\0")
    return digest.hexdigest()[:10]


def extension_name() -> str:
    """:return: The extension's module name on this machine (it carries the CPU's identity and the sources' hash)"""
    return f"sb3_srl_kernels_cpu_{_cpu_key()}_{_source_key()}"


def build_directory() -> Path:
    """
    :return: Where the extension is built and cached: ``$TORCH_EXTENSIONS_DIR`` (else ``~/.cache/torch_extensions``),
        a folder per Python and torch version, then the extension's name (CPU and sources)
    """
    root = os.environ.get("TORCH_EXTENSIONS_DIR") or os.path.join(os.path.expanduser("~"), ".cache", "torch_extensions")
    version = f"py{sys.version_info.major}{sys.version_info.minor}_torch{th.__version__.split('+')[0]}"
    return Path(root) / version / extension_name()


def is_built() -> bool:
    """:return: Whether a build of the extension is cached for this machine (loading it then takes about a second)"""
    suffix = sysconfig.get_config_var("EXT_SUFFIX") or ".so"
    folder = build_directory()
    return any((folder / f"{extension_name()}{ending}").is_file() for ending in (".so", ".pyd", suffix))


def _staged_sources(folder: Path) -> list[Path]:
    """
    Copy the sources into ``folder/csrc`` (under the build lock) and return the copies to compile. PyTorch's build
    file names the sources by their absolute paths, so compiling the package's own files would rebuild whenever
    the same version is loaded from another install (a second virtual environment, an editable checkout); the
    folder is named by the sources' hash, so its copies never change once written.

    :param folder: The build folder
    :return: The copies of ``SOURCES`` in ``folder/csrc``
    """
    staged = folder / "csrc"
    staged.mkdir(parents=True, exist_ok=True)
    for path in _source_files():
        target = staged / path.name
        content = path.read_bytes()
        # Rewritten only where missing or different (a copy cut short by a killed build), so ninja sees the rest as unchanged
        if not target.is_file() or target.read_bytes() != content:
            target.write_bytes(content)
    return [staged / source.name for source in SOURCES]


@contextlib.contextmanager
def _build_lock(folder: Path) -> Iterator[None]:
    """
    Hold ``folder/sb3_srl.lock`` while building: an OS lock (``flock``), so a build that dies (SIGKILL, SIGTERM,
    Ctrl-C) releases it, and another process waits only for a live build. PyTorch's own ``lock`` file, which stays
    behind when its build is killed, can then only be such a leftover once ours is held: it is removed, and said so.
    """
    try:
        import fcntl
    except ImportError:  # not POSIX: PyTorch's own lock file only
        yield
        return
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "sb3_srl.lock", "w") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            print(f"sb3-srl: waiting for another process that is building the kernels (lock {handle.name})", file=sys.stderr)
            fcntl.flock(handle, fcntl.LOCK_EX)
        leftover = folder / "lock"
        if leftover.exists():
            print(f"sb3-srl: removing {leftover}, left by a build of the kernels that did not finish", file=sys.stderr)
            leftover.unlink(missing_ok=True)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def load_kernels(verbose: bool = False) -> ModuleType:
    """
    Build (first call on a machine, a minute or more) and load the extension, once per process.

    :param verbose: Print the compiler's output
    :return: The extension module
    :raises RuntimeError: Where it cannot be built (no C++ compiler with OpenMP, no ninja), with the reason and the fix
    """
    result = _build(verbose)
    if isinstance(result, RuntimeError):
        raise result
    return result


@functools.cache
def _build(verbose: bool) -> ModuleType | RuntimeError:
    # The failure is kept too: a process that cannot build tries once, not at every model it trains
    from torch.utils import cpp_extension

    folder = build_directory()
    flags = ["-O3", "-march=native", "-fopenmp"]
    if platform.machine().lower() in ("x86_64", "amd64"):
        flags.append("-mprefer-vector-width=512")  # GCC's default 256 leaves half of AVX-512 unused; ignored below it
    try:
        with _build_lock(folder):
            if not is_built():
                print(
                    f"sb3-srl: building the fused CPU training kernels in {folder} (once per machine; a minute or more "
                    "on a small machine)",
                    file=sys.stderr,
                    flush=True,
                )
            return cpp_extension.load(
                name=extension_name(),
                sources=[str(source) for source in _staged_sources(folder)],
                extra_cflags=flags,
                extra_ldflags=["-fopenmp"],
                build_directory=str(folder),
                verbose=verbose,
            )
    except Exception as error:  # the compiler's and ninja's failures come as several exception types
        return RuntimeError(
            f"Could not build sb3-srl's fused CPU training kernels ({type(error).__name__}: {error}). They need a C++17 "
            "compiler with OpenMP (g++ or clang++; set CXX to choose) and ninja (`pip install sb3-srl[fused]`). "
            "Install them, or pass training_kernels='torch' (to SRL(...) or SRL.load(...)) to use the PyTorch implementation."
        )
