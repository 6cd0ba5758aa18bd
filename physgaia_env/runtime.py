"""One Taichi runtime per process, initialised on first use with the offline kernel cache.

``ti.init`` resets every field in the process, so PhysGaia-Env calls it once (and again only in
`restart_taichi`). The backend comes from the first env's ``arch`` argument, else the
``PHYSGAIA_ARCH`` environment variable, else ``cpu`` (the backend on which runs are bit-for-bit
reproducible). Compiled kernels are cached on disk (Taichi's offline cache,
``PHYSGAIA_KERNEL_CACHE`` to move it), so only the first ``gym.make`` of a scene on a machine
pays the compile time. Sampled particle
layouts and collider grids are cached next to it (``physgaia_env.solvers.layout_cache``).

Taichi's cache takes a lock file (``ticache.lock``) while it reads or writes its index, for
milliseconds; a process killed in between leaves it behind, and every later process then fails to
take it and recompiles all its kernels (warning "Lock ... failed"). A lock older than
`STALE_CACHE_LOCK_S` is removed, with a warning, before Taichi starts.

Taichi caps its kernel cache at 100 MB by default, and at the exit of every process that finds
it above the cap it deletes a quarter of the kernels, least recently used first. The 17 scenes at
three presets need more than that (this machine's cache held 225 MB), so a scene not made for a
while lost its kernels and its next reset compiled them again (Ice: 25 s instead of 4 s). The cap
is `kernel_cache_max_bytes`: ``PHYSGAIA_KERNEL_CACHE_MAX_MB`` megabytes (default
`DEFAULT_KERNEL_CACHE_MAX_MB`); Taichi's own ``TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES``, where set,
wins.

Taichi turns every kernel's Python into its IR again in every process (its offline cache keeps the
optimised LLVM IR, so it skips only the optimisation), and for every syntax node it builds a
caret-marked source excerpt, word-wrapped by ``textwrap``, that only a compile error would print:
40 % of that front-end time on this package's kernels (Ice's first reset: 1.3 of 5.5 s). For
kernels and functions defined in this package or in Taichi's own library
(`lighten_kernel_debug_info`) the excerpt is the node's first source line, no carets; those of
other files, a user's own, keep Taichi's. ``PHYSGAIA_TAICHI_FULL_DEBUG_INFO=1`` keeps Taichi's
everywhere (for someone editing a kernel here). Taichi also reads a function's source again
(``inspect``, which tokenises the file and searches ``sys.modules``), re-wraps each of its lines
and re-dedents it at every call site that inlines it: Ice's reset did that 779 times for about 80
functions. For this package's and Taichi's functions the source is read once per process
(`memoise_kernel_sources`), and the line wrapping and dedenting, pure functions, are memoised;
the IR, and so the cache keys, are unchanged.

Taichi's cache key of a kernel includes the id of every field it touches, and the ids count the
fields the process allocated before (Taichi's SNode and SNode-tree counters). So only a process
that allocates in the same order finds its kernels again: Cereal's reset, 5 s in a fresh process,
compiled 116 kernels (34 s) when JellyParty had been made before it in the same process.
`restart_taichi` gives every field back and starts the runtime afresh on the same backend, so
the next scene's kernels are those of a fresh process; a driver that runs several scenes in one
process calls it between them.

Taichi's runtime does not survive ``fork``: a child forked from a process that had initialised
it hangs in its first kernel. Envs initialise Taichi only when they first need it (their first
reset), so a parent that only made envs to read their spaces (as Gymnasium's async vector env
does) forks safely; a child of a parent that did run Taichi is refused at once, with the fix.
"""

from __future__ import annotations

import contextlib
import functools
import math
import os
import sys
import time
import types
import warnings
from collections.abc import Callable

_ARCHES = ("cpu", "cuda", "gpu")
#: Seconds after which Taichi's kernel-cache lock counts as left behind by a killed process.
STALE_CACHE_LOCK_S = 60.0
#: Default cap of Taichi's kernel cache, in megabytes (module docstring).
DEFAULT_KERNEL_CACHE_MAX_MB = 1024
#: Taichi stores the cap in a C ``int`` of bytes.
_MAX_KERNEL_CACHE_MB = (2**31 - 1) // 2**20
_initialised_arch: str | None = None
_we_initialised = False  # whether `ensure_taichi` called ti.init (not the application)
#: Called by `restart_taichi` before the runtime goes; each gives back what it holds, or raises to refuse.
_before_restart: list[Callable[[], None]] = []
_forked_from: int | None = None  # pid of the parent whose initialised Taichi runtime this process inherited


def _note_fork() -> None:
    global _forked_from
    taichi = sys.modules.get("taichi")
    if _forked_from is None and taichi is not None and taichi.lang.impl.get_runtime().prog is not None:
        _forked_from = os.getppid()


os.register_at_fork(after_in_child=_note_fork)


def clear_stale_cache_lock(cache_dir: str) -> bool:
    """Remove `cache_dir`'s ``ticache.lock`` if it is older than `STALE_CACHE_LOCK_S` (module
    docstring); returns whether it did."""
    lock = os.path.join(cache_dir, "ticache.lock")
    try:
        age = time.time() - os.stat(lock).st_mtime
    except FileNotFoundError:
        return False
    if age <= STALE_CACHE_LOCK_S:
        return False
    warnings.warn(f"removing Taichi's kernel-cache lock {lock}, left {age:.0f} s ago by a process killed while holding it "
                  "(with it in place every process recompiles all its kernels)", RuntimeWarning, stacklevel=3)
    with contextlib.suppress(FileNotFoundError):
        os.remove(lock)
    return True


def megabytes_setting(name: str, default_mb: float, *, minimum_mb: float = 0.0, maximum_mb: float = math.inf,
                      why: str = "") -> int:
    """Bytes of environment variable `name`, read as megabytes ("64", "2.5"), `default_mb` where it is
    unset. A value that is not a finite number in [`minimum_mb`, `maximum_mb`] raises, naming the
    variable, the range and `why` it is that range. The package's size caps all read their settings here."""
    text = os.environ.get(name)
    if text is None:
        return int(default_mb * 2**20)
    bounds = f">= {minimum_mb:g}" if maximum_mb == math.inf else f"in {minimum_mb:g} .. {maximum_mb:g}"
    try:
        megabytes = float(text)
    except ValueError:
        megabytes = math.nan
    if not (math.isfinite(megabytes) and minimum_mb <= megabytes <= maximum_mb):
        raise ValueError(f"{name} must be a finite number of megabytes {bounds}{why}, got {text!r}")
    return int(megabytes * 2**20)


def kernel_cache_max_bytes() -> int | None:
    """The kernel cache's size cap to give Taichi, in bytes: ``PHYSGAIA_KERNEL_CACHE_MAX_MB``
    megabytes (default `DEFAULT_KERNEL_CACHE_MAX_MB`); None where Taichi's own
    ``TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES`` is set (it then applies)."""
    if os.environ.get("TI_OFFLINE_CACHE_MAX_SIZE_OF_FILES"):
        return None
    return megabytes_setting("PHYSGAIA_KERNEL_CACHE_MAX_MB", DEFAULT_KERNEL_CACHE_MAX_MB, minimum_mb=1,
                             maximum_mb=_MAX_KERNEL_CACHE_MB, why=" (Taichi keeps the cap in a 32-bit count of bytes)")


@functools.lru_cache(maxsize=None)
def _is_ours_or_taichis(file: str) -> bool:
    """Whether `file` is a module of this package or of Taichi's library (asked once per syntax
    node: tens of thousands of times per reset)."""
    import taichi

    folders = tuple(os.path.dirname(os.path.abspath(module.__file__)) + os.sep for module in (sys.modules[__package__], taichi))
    return os.path.abspath(file).startswith(folders)


def memoise_kernel_sources() -> bool:
    """Read the source of each kernel and function of this package and of Taichi's library once
    per process (module docstring); returns whether it did. A Taichi without the private names
    this wraps (``kernel_impl.getsourcelines`` and ``getsourcefile``, ``kernel_impl.textwrap``,
    Taichi 1.x) is left as is."""
    try:
        from taichi.lang import kernel_impl
        from taichi.lang.ast import checkers
    except ImportError:
        return False
    lines_of, file_of = getattr(kernel_impl, "getsourcelines", None), getattr(kernel_impl, "getsourcefile", None)
    wrap = getattr(kernel_impl, "textwrap", None)
    if lines_of is None or file_of is None or getattr(wrap, "fill", None) is None:
        return False
    if getattr(lines_of, "_physgaia_memo", False):
        return False
    memo_lines = functools.lru_cache(maxsize=None)(lines_of)
    memo_file = functools.lru_cache(maxsize=None)(file_of)

    def ours(function) -> bool:
        code = getattr(function, "__code__", None)
        return code is not None and _is_ours_or_taichis(code.co_filename)

    def getsourcelines(function):
        if not ours(function):
            return lines_of(function)
        lines, first = memo_lines(function)
        return list(lines), first

    def getsourcefile(function):
        return memo_file(function) if ours(function) else file_of(function)

    getsourcelines._physgaia_memo = True
    kernel_impl.getsourcelines = checkers.getsourcelines = getsourcelines
    kernel_impl.getsourcefile = checkers.getsourcefile = getsourcefile
    # Taichi re-wraps every source line and re-dedents every source at every call site: pure functions, memoised.
    kernel_impl.textwrap = types.SimpleNamespace(fill=functools.lru_cache(maxsize=None)(wrap.fill),
                                                 dedent=functools.lru_cache(maxsize=None)(wrap.dedent))
    return True


def lighten_kernel_debug_info() -> bool:
    """Give the kernels and functions of this package and of Taichi's library a one-line source
    excerpt per syntax node instead of Taichi's caret-marked, word-wrapped one (module
    docstring); returns whether it did. A Taichi without the
    private hook this replaces (``ASTTransformerContext.get_pos_info``, Taichi 1.x) is left as is."""
    if os.environ.get("PHYSGAIA_TAICHI_FULL_DEBUG_INFO") == "1":
        return False
    try:
        from taichi.lang.ast.ast_transformer_utils import ASTTransformerContext
    except ImportError:
        return False
    full = getattr(ASTTransformerContext, "get_pos_info", None)
    if full is None or getattr(full, "_physgaia_light", False):
        return False
    def get_pos_info(self, node):
        if not _is_ours_or_taichis(str(self.file)):
            return full(self, node)
        line = self.src[node.lineno - 1] if 0 < node.lineno <= len(self.src) else ""
        return f'File "{self.file}", line {node.lineno + self.lineno_offset}, in {self.func.func.__name__}:\n{line}\n'

    get_pos_info._physgaia_light = True
    ASTTransformerContext.get_pos_info = get_pos_info
    return True


def check_arch(arch: str | None = None) -> str:
    """The backend `arch` asks for, validated against this process's Taichi runtime (initialises nothing)."""
    wanted = arch or os.environ.get("PHYSGAIA_ARCH", "cpu")
    if wanted not in _ARCHES:
        raise ValueError(f"arch must be one of {_ARCHES}, got {wanted!r}")
    if _initialised_arch is not None and arch is not None and arch != _initialised_arch:
        raise RuntimeError(
            f"Taichi already runs on {_initialised_arch!r} in this process; an env cannot switch to {arch!r}. "
            "Start a new process (or set PHYSGAIA_ARCH before the first env)"
        )
    return wanted


def ensure_taichi(arch: str | None = None) -> str:
    """Initialise Taichi once (returns the backend in use); a conflicting request raises."""
    global _initialised_arch, _we_initialised
    wanted = check_arch(arch)
    if _forked_from is not None:
        raise RuntimeError(
            f"this process was forked from process {_forked_from}, which had initialised Taichi, and Taichi's "
            "runtime does not survive fork (the first kernel would hang). Start worker processes with the 'spawn' "
            "or 'forkserver' method: gym.make_vec(..., vectorization_mode='async', vector_kwargs={'context': 'spawn'}), "
            "multiprocessing.get_context('spawn'); or create no env in the parent before forking"
        )
    if _initialised_arch is not None:
        return _initialised_arch
    import taichi as ti

    lighten_kernel_debug_info()
    memoise_kernel_sources()
    if ti.lang.impl.get_runtime().prog is not None:  # the application initialised Taichi itself
        _initialised_arch = "cpu" if ti.lang.impl.current_cfg().arch in (ti.x64, ti.arm64) else "cuda"
        _we_initialised = False
        return _initialised_arch
    options = {"offline_cache": True, "default_fp": ti.f32, "random_seed": 0, "log_level": ti.WARN}
    cache = os.environ.get("PHYSGAIA_KERNEL_CACHE")
    if cache:
        options["offline_cache_file_path"] = cache
    cap = kernel_cache_max_bytes()
    if cap is not None:
        options["offline_cache_max_size_of_files"] = cap
    clear_stale_cache_lock(cache or ti.lang.impl.default_cfg().offline_cache_file_path)
    ti.init(arch={"cpu": ti.cpu, "cuda": ti.cuda, "gpu": ti.gpu}[wanted], **options)
    _initialised_arch, _we_initialised = wanted, True
    return wanted


def before_restart(hook: Callable[[], None]) -> None:
    """Have `restart_taichi` call `hook` first: it gives back the Taichi objects its module keeps,
    or raises (with the fix) while they are in use."""
    if hook not in _before_restart:
        _before_restart.append(hook)


def restart_taichi() -> str | None:
    """Give back every Taichi field and kernel instance, and start Taichi again on the same backend,
    so that the kernels compiled next have a fresh process's cache keys (module docstring); returns
    the backend, or None where Taichi had not been started.

    Refused while an env is open (close it first). Any World, Simulator or solver made before is
    unusable afterwards. Also refused where the application initialised Taichi itself: its own
    fields would go too (call ``ti.init`` yourself)."""
    global _initialised_arch
    if _initialised_arch is None:
        return None
    import taichi as ti

    if not _we_initialised:
        raise RuntimeError("the application initialised Taichi itself, so PhysGaia-Env does not restart it "
                           "(its own fields would be lost); call ti.init(...) yourself between scenes")
    for hook in _before_restart:
        hook()
    arch, _initialised_arch = _initialised_arch, None
    ti.reset()  # writes this runtime's new kernels to the cache; ensure_taichi then sees no runtime and starts one
    return ensure_taichi(arch)
