"""Compile generated kernels on first use and cache the shared libraries.

The library is keyed by a hash of the complete C++ source, the compiler's version, the
flags and the CPU's vector ISA (``-march=native`` code must not run on another CPU), and
lives in ``$SNAKEJAX_CACHE`` (default ``~/.cache/snakejax/kernels``).  Concurrent builders
(``pytest -n 2``) wait on one lock file per key; the library is written under a
per-process name and renamed into place, so a reader never sees half a file.

``SNAKEJAX_KERNEL=0`` turns the kernel off; without a compiler, or when a build fails,
:func:`available` is false and callers fall back to the pure-JAX engine with one warning.
"""

from __future__ import annotations

import ctypes
import fcntl
import functools
import hashlib
import json
import os
import pathlib
import shutil
import subprocess
import sys
import time
import warnings

HERE = pathlib.Path(__file__).parent
FLAGS = ("-O2", "-march=native", "-std=c++17", "-fPIC", "-shared", "-pthread", "-fno-math-errno", "-Wno-psabi",
         "-ffp-contract=off", "-fno-semantic-interposition")
"""Compiler flags: IEEE arithmetic as XLA without fast math (no contraction into FMAs, no
reassociation); ``-fno-math-errno`` only lets ``sqrt`` and rounding vectorise."""


class KernelUnavailable(RuntimeError):
    """No compiler, the kernel is disabled, or its build failed."""


def enabled() -> bool:
    """Whether ``SNAKEJAX_KERNEL`` allows the kernel (unset or anything but 0/false/off/no)."""
    return os.environ.get("SNAKEJAX_KERNEL", "1").strip().lower() not in ("0", "false", "off", "no")


def compiler() -> str | None:
    """The C++ compiler: ``$CXX`` if set (None if it is not found), else ``g++`` or ``c++``."""
    env = os.environ.get("CXX")
    for c in (env,) if env else ("g++", "c++"):
        if shutil.which(c):
            return shutil.which(c)
    return None


def require_compiler() -> str:
    """The compiler :func:`build` will use; raises :class:`KernelUnavailable` if the kernel is
    disabled or no compiler is found (checked before any code is generated)."""
    if not enabled():
        raise KernelUnavailable("the kernel is disabled (SNAKEJAX_KERNEL=0)")
    cxx = compiler()
    if cxx is None:
        raise KernelUnavailable("no C++ compiler found (set CXX, or install g++)")
    return cxx


@functools.lru_cache(maxsize=1)
def compiler_version(cxx: str) -> str:
    return subprocess.run([cxx, "--version"], capture_output=True, text=True, check=True).stdout.splitlines()[0]


@functools.lru_cache(maxsize=1)
def cpu_flags() -> frozenset[str]:
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("flags"):
                return frozenset(line.split(":", 1)[1].split())
    except OSError:
        pass
    return frozenset()


def cpu_model() -> str:
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    import platform

    return platform.processor() or platform.machine()


def vector_bytes() -> int:
    """SIMD register width the kernel is generated for: 64 (AVX-512F), 32 (AVX2) or 16
    (``$SNAKEJAX_VECTOR_BYTES`` overrides)."""
    env = os.environ.get("SNAKEJAX_VECTOR_BYTES")
    if env:
        if env not in ("16", "32", "64"):
            raise ValueError(f"SNAKEJAX_VECTOR_BYTES must be 16, 32 or 64, got {env!r}")
        return int(env)
    flags = cpu_flags()
    if "avx512f" in flags:
        return 64
    if "avx2" in flags:
        return 32
    return 16


def vector_isa() -> str:
    return {64: "avx512", 32: "avx2", 16: "sse"}[vector_bytes()]


def cache_dir() -> pathlib.Path:
    root = os.environ.get("SNAKEJAX_CACHE")
    return pathlib.Path(root) if root else pathlib.Path.home() / ".cache" / "snakejax" / "kernels"


def _writable_cache() -> pathlib.Path:
    """:func:`cache_dir`, or a per-user folder under the temporary directory if it cannot be
    created (a read-only home)."""
    import tempfile

    for root in (cache_dir(), pathlib.Path(tempfile.gettempdir()) / f"snakejax-kernels-{os.getuid()}"):
        try:
            root.mkdir(parents=True, exist_ok=True)
            if os.access(root, os.W_OK):
                return root
        except OSError:
            continue
    raise KernelUnavailable(f"no writable kernel cache ({cache_dir()} or the temporary directory)")


def include_dir() -> str:
    import jax.ffi

    return jax.ffi.include_dir()


MATH = {  # helper -> (libm name, arity, in libmvec)
    "vsqrt": ("__builtin_sqrt", 1, False), "vfloor": ("__builtin_floor", 1, False),
    "vceil": ("__builtin_ceil", 1, False), "vround": ("__builtin_round", 1, False),
    "vexp": ("exp", 1, True), "vexp2": ("exp2", 1, True), "vexpm1": ("expm1", 1, True), "vlog": ("log", 1, True),
    "vlog1p": ("log1p", 1, True), "vsin": ("sin", 1, True), "vcos": ("cos", 1, True), "vtan": ("tan", 1, True),
    "vtanh": ("tanh", 1, True), "vasin": ("asin", 1, True), "vacos": ("acos", 1, True), "vatan": ("atan", 1, True),
    "vcbrt": ("cbrt", 1, True), "verf": ("erf", 1, True), "vatan2": ("atan2", 2, True), "vpow": ("pow", 2, True),
    "vfmod": ("fmod", 2, False),
}
"""Per-lane math the generated code calls.  With libmvec (glibc's vector math library, ≤ 4
ulp) the kernel's float type uses its SIMD variants; everything else loops over lanes
calling libm (``sqrt`` and rounding compile to vector instructions)."""

MVEC_ISA = {64: "e", 32: "d", 16: "b"}


def math_helpers(lanes: int, float_bytes: int, mvec: bool) -> str:
    """C++ of the math helpers for both float types (see :data:`MATH`)."""
    out = []
    for _ctype, vec, nbytes, suffix in (("float", "vf32", 4, "f"), ("double", "vf64", 8, "")):
        use_mvec = mvec and nbytes == float_bytes
        for helper, (fn, arity, in_mvec) in MATH.items():
            if (helper == "vfmod" and vec == "vf32") or helper == "vsqrt":
                continue  # runtime.h: vectorised (fmodf exactly, sqrt as one instruction)
            params = ", ".join(f"{vec} {a}" for a in "ab"[:arity])
            if use_mvec and in_mvec:
                sym = f"_ZGV{MVEC_ISA[lanes * float_bytes]}N{lanes}{'v' * arity}_{fn}{suffix}"
                out.append(f'extern "C" {vec} {sym}({params});')
                out.append(f"static inline {vec} {helper}({params}) {{ return {sym}({', '.join('ab'[:arity])}); }}")
            else:
                call = fn + suffix
                args = ", ".join(f"{a}[i]" for a in "ab"[:arity])
                out.append(f"static inline {vec} {helper}({params}) {{ {vec} r; for (int i = 0; i < W; ++i) "
                           f"r[i] = {call}({args}); return r; }}")
    return "\n".join(out)


def compose(group_source: str, inputs, outputs, lanes: int, mask_bits: int, mvec: bool = True) -> str:
    """The complete translation unit: runtime, the generated group function, ports, driver."""

    def table(name, ports):
        rows = []
        for p in ports:
            mem = 1 if p.dtype == "bool" else int(p.dtype[-2:]) // 8
            vec = mask_bits // 8 if p.dtype == "bool" else mem
            rows.append(f"  {{{p.size}, {mem}, {vec}, {int(p.lane)}, {int(p.dtype == 'bool')}, {int(p.rows)}}},")
        body = "\n".join(rows) if rows else "  {0, 0, 0, 0, 0, 0},"
        return f"static const Port {name}[] = {{\n{body}\n}};"

    return "\n".join([
        "// Generated by snakejax.kernel from the engine's jaxpr: do not edit.",
        f"#define SNAKEJAX_LANES {lanes}",
        f"#define SNAKEJAX_MASK_BITS {mask_bits}",
        "#define SNAKEJAX_WITH_FFI 1",
        (HERE / "runtime.h").read_text(),
        math_helpers(lanes, mask_bits // 8, mvec),
        group_source,
        f"constexpr int N_IN = {len(inputs)};",
        f"constexpr int N_OUT = {len(outputs)};",
        table("IN_PORTS", inputs),
        table("OUT_PORTS", outputs),
        (HERE / "driver.h").read_text(),
    ])


def library_key(source: str) -> str:
    cxx = compiler()
    if cxx is None:
        raise KernelUnavailable("no C++ compiler found (set CXX, or install g++)")
    h = hashlib.sha256()
    for part in (source, compiler_version(cxx), " ".join(FLAGS), " ".join(sorted(cpu_flags())), include_dir()):
        h.update(part.encode())
        h.update(b"\0")
    return h.hexdigest()[:24]


def build(source: str, libs: tuple[str, ...] = ()) -> pathlib.Path:
    """The shared library of ``source``: from the cache, or compiled now (minutes for a
    large kernel; one process builds while the others wait)."""
    cxx = require_compiler()
    try:
        key = library_key(source + " ".join(libs))
    except (OSError, subprocess.SubprocessError) as e:
        raise KernelUnavailable(f"cannot run the compiler {cxx}: {e}") from e
    root = _writable_cache()
    lib = root / f"snakejax_{key}.so"
    if lib.exists():
        return lib
    with open(root / f"snakejax_{key}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if lib.exists():
            return lib
        src = root / f"snakejax_{key}.{os.getpid()}.cc"
        tmp = root / f"snakejax_{key}.{os.getpid()}.so"
        src.write_text(source)
        cmd = [cxx, *FLAGS, "-I", include_dir(), str(src), "-o", str(tmp), "-Wl,-z,defs", *libs]
        if sys.stderr is not None and sys.stderr.isatty():
            print(f"snakejax: building the fused CPU kernel for this model ({len(source) // 1024} kB of C++, "
                  "once per model and machine; about a minute)...", file=sys.stderr, flush=True)
        start = time.perf_counter()
        try:
            proc = subprocess.run(cmd, capture_output=True, text=True)
        except OSError as e:
            raise KernelUnavailable(f"cannot run the compiler {cxx}: {e}") from e
        _log_build(key, len(source), time.perf_counter() - start)
        if proc.returncode != 0:
            tmp.unlink(missing_ok=True)
            raise KernelUnavailable(f"kernel build failed ({' '.join(cmd)}):\n{proc.stderr[-4000:]}")
        os.replace(tmp, lib)
        os.replace(src, root / f"snakejax_{key}.cc")  # kept next to the library, for reading
    return lib


def _log_build(key: str, size: int, seconds: float) -> None:
    """With ``SNAKEJAX_KERNEL_LOG=FILE``, append one JSON line per kernel compiled: its key,
    source size (bytes), compile wall time (s), and the pytest test that asked for it, if any."""
    path = os.environ.get("SNAKEJAX_KERNEL_LOG")
    if not path:
        return
    rec = {"key": key, "bytes": size, "seconds": round(seconds, 2), "test": os.environ.get("PYTEST_CURRENT_TEST")}
    with open(path, "a") as f:
        f.write(json.dumps(rec) + "\n")


@functools.lru_cache(maxsize=64)
def load(path: str) -> ctypes.CDLL:
    lib = ctypes.CDLL(path)
    lib.snakejax_run.argtypes = [ctypes.c_int64, ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int64, ctypes.c_int64]
    lib.snakejax_run.restype = ctypes.c_int
    lib.snakejax_lanes.restype = ctypes.c_int
    return lib


_warned = set()


def warn_fallback(reason: str):
    """Warn once per reason that the pure-JAX engine is used instead of the kernel."""
    if reason not in _warned:
        _warned.add(reason)
        warnings.warn(f"snakejax: fused CPU kernel unavailable, using the pure-JAX engine: {reason}",
                      RuntimeWarning, stacklevel=3)
