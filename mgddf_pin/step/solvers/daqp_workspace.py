"""One DAQP workspace driven through DAQP's C API (ctypes), on arrays the caller owns.

``daqp.Model`` (DAQP's Cython interface) converts every array it is given into a memoryview on
each ``update`` and returns a copy of ``x`` and a new dict from each ``solve``: its ``update`` +
``solve`` of our warm-started step QP take 3.0 us, the two C calls below 1.3 us (the ball-catch
QPs). Here the problem struct points at the caller's arrays once, and a step is::

    daqp_update_ldp(mask, work, qp)    re-form what ``mask`` names from the arrays
    daqp_solve(res, work)              warm-started from the last active set; x into ``x``

with ``mask`` the sum of ``UPDATE_RINV`` (H changed), ``UPDATE_M`` (the rows changed),
``UPDATE_V`` (f changed) and ``UPDATE_D`` (the bounds changed). These are the calls
``daqp.Model`` itself makes (``daqp.pyx``); the rows' working set is kept across an
``UPDATE_M`` update as there.

The structs (``DAQPProblem``, ``DAQPResult``, ``DAQPSettings``) are those of DAQP 0.11's
``api.h`` / ``types.h``. The workspace itself is opaque here: a zeroed block that DAQP's own
``allocate_daqp_settings`` and ``setup_daqp`` fill in. Its settings pointer is found as the one
word ``allocate_daqp_settings`` writes into the zeroed block, and the settings layout is checked
against ``daqp.Model().settings`` (read by the compiled interface) before it is written; another
DAQP version, or a layout that does not match, raises :class:`~mgddf_pin.exceptions.SolverError`
naming the fix instead of writing into memory it does not know.
"""

from __future__ import annotations

import ctypes
from ctypes import POINTER, byref, c_double, c_int, c_void_p
from importlib import metadata

import numpy as np

from ...exceptions import SolverError

DAQP_SERIES = "0.11"  # the DAQP release series whose structs are written below
UPDATE_RINV, UPDATE_M, UPDATE_V, UPDATE_D = 1, 2, 4, 8  # daqp constants.h DAQP_UPDATE_*
EQUALITY = 5  # sense of an equality row (DAQP_ACTIVE + DAQP_IMMUTABLE)
WORK_BYTES = 8192  # the opaque workspace block: sizeof(DAQPWorkspace) is ~0.6 KB in 0.11


def equality_sense(n: int, m_eq: int, m_in: int = 0) -> np.ndarray:
    """DAQP's ``sense`` (n + m_eq + m_in,) int for ``n`` simple bounds, then ``m_eq`` equality
    rows (``EQUALITY``), then ``m_in`` inequality rows."""
    sense = np.zeros(n + m_eq + m_in, dtype=np.intc)
    sense[n:n + m_eq] = EQUALITY
    return sense


class _Problem(ctypes.Structure):
    _fields_ = [("n", c_int), ("m", c_int), ("ms", c_int), ("H", c_void_p), ("f", c_void_p),
                ("A", c_void_p), ("bupper", c_void_p), ("blower", c_void_p),
                ("sense", c_void_p), ("break_points", c_void_p), ("nh", c_int),
                ("problem_type", c_int)]


class _Result(ctypes.Structure):
    _fields_ = [("x", c_void_p), ("lam", c_void_p), ("fval", c_double),
                ("soft_slack", c_double), ("exitflag", c_int), ("iter", c_int),
                ("nodes", c_int), ("solve_time", c_double), ("setup_time", c_double)]


class _Settings(ctypes.Structure):
    _fields_ = ([(k, c_double) for k in ("primal_tol", "dual_tol", "zero_tol", "pivot_tol",
                                         "progress_tol")]
                + [("cycle_tol", c_int), ("iter_limit", c_int)]
                + [(k, c_double) for k in ("fval_bound", "eps_prox", "eta_prox", "rho_soft",
                                           "rel_subopt", "abs_subopt", "sing_tol",
                                           "refactor_tol", "time_limit", "w_soft")]
                + [("eq_reduction", c_int), ("presolve", c_int)])


_lib: ctypes.CDLL | None = None
_libc_free = None  # the C library's free (for the settings of a refused set-up)


def library() -> ctypes.CDLL:
    """DAQP's compiled extension as a C library (its C symbols are exported), checked once."""
    global _lib, _libc_free
    if _lib is None:
        import daqp

        version = metadata.version("daqp")
        if not version.startswith(DAQP_SERIES + "."):
            raise SolverError(f"daqp {version} is installed; the DAQP backend drives DAQP "
                              f"{DAQP_SERIES}'s C structs: pip install 'daqp>={DAQP_SERIES},"
                              f"<0.12'")
        try:
            lib = ctypes.CDLL(daqp.__file__)
            for name, args, res in (
                    ("allocate_daqp_settings", [c_void_p], None),
                    ("setup_daqp", [c_void_p, c_void_p, POINTER(c_double)], c_int),
                    ("free_daqp_workspace", [c_void_p], None),
                    ("free_daqp_ldp", [c_void_p], None),
                    ("daqp_update_ldp", None, c_int), ("daqp_solve", None, None)):
                fn = getattr(lib, name)
                fn.restype = res
                if args is not None:  # the per-step calls take c_void_p objects made once
                    fn.argtypes = args
        except (OSError, AttributeError) as exc:
            raise SolverError(f"the installed daqp ({daqp.__file__}) does not export DAQP's C "
                              f"API ({exc}); use --solver proxsuite") from None
        try:
            _libc_free = ctypes.CDLL(None).free
            _libc_free.argtypes, _libc_free.restype = [c_void_p], None
        except (OSError, TypeError, AttributeError):  # no C library by that name: a leak
            _libc_free = None                          # of ~150 bytes per refused set-up
        _lib = lib
    return _lib


def _pointer(a: np.ndarray | None, shape: tuple[int, ...], dtype: type, name: str) -> int | None:
    """The data address of ``a`` after checking it is what DAQP reads there."""
    if a is None:
        return None
    if (not isinstance(a, np.ndarray) or a.shape != shape or a.dtype != dtype
            or not a.flags.c_contiguous):
        got = (getattr(a, "shape", None), getattr(a, "dtype", None))
        raise SolverError(f"DAQP workspace: {name} must be a C-contiguous {np.dtype(dtype)} "
                          f"array of shape {shape}; got {got}")
    return a.ctypes.data


class DAQPWorkspace:
    """A set-up DAQP workspace reading ``H`` (n, n), ``f`` (n,), ``A`` (m - n, n), ``bupper``,
    ``blower`` (m,) and ``sense`` (m,) int from the given arrays (kept referenced; the first
    ``n`` bounds are the simple bounds on x). The solution goes into ``x`` (n,), the
    multipliers into ``lam`` (m,).

    ``setup_flag`` is ``setup_daqp``'s flag (< 0: refused, e.g. a singular Hessian; the
    workspace is then not usable). ``primal_tol`` [the bounds' units], ``iter_limit`` and
    ``time_limit`` [s] (0: none) are DAQP's settings of those names.
    """

    def __init__(self, H: np.ndarray, f: np.ndarray, A: np.ndarray, bupper: np.ndarray,
                 blower: np.ndarray, sense: np.ndarray, *, primal_tol: float = 1e-6,
                 iter_limit: int = 1000, time_limit: float = 0.0) -> None:
        lib = library()
        self._free = (lib.free_daqp_workspace, lib.free_daqp_ldp)  # for __del__ at exit too
        self._freed = True  # nothing allocated yet
        n = int(np.shape(H)[0])
        m = n + int(np.shape(A)[0])  # the simple bounds, then one bound pair per row
        self.n, self.m = n, m
        self.x, self.lam = np.zeros(n), np.zeros(m)
        self._work = ctypes.create_string_buffer(WORK_BYTES)
        self._work_p = c_void_p(ctypes.addressof(self._work))
        lib.allocate_daqp_settings(self._work_p)
        self._freed = False  # from here on __del__ frees what DAQP allocated
        self.settings: _Settings | None = self._settings()
        self.settings.primal_tol, self.settings.iter_limit = float(primal_tol), int(iter_limit)
        self.settings.time_limit = float(time_limit)
        self._arrays: dict[str, np.ndarray | None] = {}
        self._qp = _Problem(n=n, m=m, ms=n, nh=0, problem_type=0)
        self._qp_p = c_void_p(ctypes.addressof(self._qp))
        self.point(H=H, f=f, A=A, bupper=bupper, blower=blower)
        self._qp.sense = _pointer(sense, (m,), np.intc, "sense")
        self._arrays["sense"] = sense
        self._res = _Result(x=self.x.ctypes.data, lam=self.lam.ctypes.data)
        self._res_p = c_void_p(ctypes.addressof(self._res))
        setup_time = c_double(0.0)
        self.setup_flag = int(lib.setup_daqp(self._qp_p, self._work_p, byref(setup_time)))
        if self.setup_flag < 0:
            # setup_daqp freed its parts and let go of the settings it did not allocate
            # (work->settings = NULL, as daqp.Model meets it): they are ours to free
            if _libc_free is not None:
                _libc_free(ctypes.addressof(self.settings))
            self.settings = None
        self._update, self._solve = lib.daqp_update_ldp, lib.daqp_solve

    def _settings(self) -> _Settings:
        """The settings ``allocate_daqp_settings`` wrote: the one non-zero word of the zeroed
        block is their pointer; their layout is checked against DAQP's Cython interface."""
        import daqp

        words = np.frombuffer(self._work, dtype=np.uint64)
        written = np.flatnonzero(words)
        if written.size != 1:
            raise SolverError(f"DAQP workspace: allocate_daqp_settings wrote {written.size} "
                              f"words (expected its one settings pointer); this DAQP is not "
                              f"{DAQP_SERIES}: pip install 'daqp>={DAQP_SERIES},<0.12'")
        settings = _Settings.from_address(int(words[written[0]]))
        reference = daqp.Model().settings
        wrong = [k for k, _t in _Settings._fields_
                 if k not in reference or getattr(settings, k) != reference[k]]
        if wrong:
            raise SolverError(f"DAQP workspace: the settings struct does not match this DAQP's "
                              f"(fields {wrong}); pip install 'daqp>={DAQP_SERIES},<0.12'")
        return settings

    def point(self, *, H: np.ndarray | None = None, f: np.ndarray | None = None,
              A: np.ndarray | None = None, bupper: np.ndarray | None = None,
              blower: np.ndarray | None = None) -> None:
        """Read the given parts from these arrays from now on (shapes as at set-up; kept
        referenced). Call :meth:`update` with the matching mask before the next solve."""
        n, m, qp = self.n, self.m, self._qp
        for name, a, shape in (("H", H, (n, n)), ("f", f, (n,)), ("A", A, (m - n, n)),
                               ("bupper", bupper, (m,)), ("blower", blower, (m,))):
            if a is None:
                continue
            if name == "A" and m == n:
                continue  # no rows: DAQP reads no A
            setattr(qp, name, _pointer(a, shape, np.float64, name))
            self._arrays[name] = a

    def _usable(self) -> None:
        if self.setup_flag < 0:  # DAQP freed the parts a solve would read
            raise SolverError(f"DAQP workspace: its set-up was refused (flag {self.setup_flag}, "
                              f"e.g. a Hessian that is not positive definite); it cannot solve")

    def update(self, mask: int) -> int:
        """``daqp_update_ldp``: re-form what ``mask`` names; its flag (< 0: failed)."""
        self._usable()
        return self._update(mask, self._work_p, self._qp_p)

    def solve(self) -> tuple[int, int]:
        """``daqp_solve`` into ``x``, ``lam``: ``(exitflag, iterations)``, exitflag
        > 0 solved."""
        self._usable()
        self._solve(self._res_p, self._work_p)
        return self._res.exitflag, self._res.iter

    def calls(self) -> tuple:
        """The per-step calls bound to this workspace, for a caller's hot loop:
        ``(update, work, qp, solve, res, result)``; a step is ``update(mask, work, qp)`` (its
        flag) then ``solve(res, work)``, reading ``result.exitflag``, ``result.iter``. The
        caller keeps this workspace referenced while it uses them (they hold addresses)."""
        self._usable()
        return self._update, self._work_p, self._qp_p, self._solve, self._res_p, self._res

    @property
    def result(self) -> _Result:
        """The result struct of the last solve (``exitflag``, ``iter``, ...)."""
        return self._res

    def addresses(self) -> tuple[int, int, int, int, int]:
        """``(update, solve, work, qp, res)``: the addresses of ``daqp_update_ldp`` and
        ``daqp_solve`` and of this workspace's structs, for compiled code that makes the
        calls of :meth:`calls` itself (:mod:`mgddf_pin.step.compiled.fused`; it keeps this
        workspace referenced)."""
        self._usable()
        return (ctypes.cast(self._update, c_void_p).value, ctypes.cast(self._solve, c_void_p).value,
                ctypes.addressof(self._work), ctypes.addressof(self._qp),
                ctypes.addressof(self._res))

    @staticmethod
    def result_offset(field: str) -> int:
        """The byte offset of ``field`` in DAQP's result struct."""
        return getattr(_Result, field).offset

    def __reduce__(self):
        raise SolverError("a DAQP workspace holds DAQP's C memory and pointers into its arrays: "
                          "it cannot be copied or pickled; make a new solver where it is needed")

    def __del__(self) -> None:
        if not getattr(self, "_freed", True):
            self._freed = True
            free_workspace, free_ldp = self._free
            free_workspace(self._work_p)  # its settings too
            free_ldp(self._work_p)
