"""Batched poses and exact Jacobian of an :class:`~drake_calib.model.chain.OpChain` in few, large
numpy operations (the identification hot path).

The chain of every tool is normalised to ``C_0 · V_1 · C_1 · V_2 · … · V_m · C_m``: constant runs
C_i (4×4 per parameter vector e, the same for every configuration) between the ops V_i whose
value depends on the configuration (joint motions, feature terms). Per evaluation:

* per e (cached for the last e): every constant op's 4×4 from templates in one shot
  (``A + cos v·B_c + sin v·B_s + v·B_t``), the prefix products of all runs slot by slot, and for
  every parameter inside a run its op's axis and origin expressed in the frame at the *end* of
  the run; and the pre-multiplied templates of ``G_i = V_i · C_i``;
* per configuration batch: the values of all V_i at once, every G_i at once (one batched
  product of (1, cos, sin, value) with the templates), then m batched 4×4 products
  ``F_i = F_{i−1} · G_i``; for one tool, the axes and origins of every parameter's op from one
  matrix product of the frames side by side with a dense (4(m+1) × 2P) matrix of the local
  vectors — already in parameter order — and the screw columns ``[ω × (p_end − o); ω]``
  (revolute) and ``[u; 0]`` (prismatic) for all parameters at once, in blocks of CHUNK
  configurations (work arrays reused per thread: fresh large arrays cost page faults). Several
  tools (targets): the trunk once, each branch from its end frame, local vectors gathered.
* BLAS is held at one thread inside (:mod:`drake_calib.blas`): two OpenBLAS threads made the
  batched products several times slower on the 2-core machines.

Same numbers as :meth:`OpChain.evaluate_reference` up to rounding (≈1e-16 relative; a test
checks it); the cost per evaluation no longer grows with the number of ops in Python.
"""
from __future__ import annotations

import threading

import numpy as np

from drake_calib.blas import ONE_THREAD_BLAS

_PAIRS = [(1, 2), (2, 0), (0, 1)]
ONE = "one"
CHUNK = 512    # configurations per block of the Jacobian assembly (measured: 256–2048 alike)


def _templates(op):
    """(A, B_c, B_s, B_t) with op matrix = A + cos(v)·B_c + sin(v)·B_s + v·B_t."""
    A, Bc, Bs, Bt = np.eye(4), np.zeros((4, 4)), np.zeros((4, 4)), np.zeros((4, 4))
    if op.kind == "F":
        A = np.array(op.matrix, float)
    elif op.kind == "T":
        Bt[op.axis, 3] = 1.0
    else:
        i, j = _PAIRS[op.axis]
        A[i, i] = A[j, j] = 0.0
        Bc[i, i] = Bc[j, j] = 1.0
        Bs[i, j], Bs[j, i] = -1.0, 1.0
    return A, Bc, Bs, Bt


class _Path:
    """One segment list (the trunk, or a branch after the trunk) as runs[0..m] and varies[1..m]."""

    def __init__(self, segs):
        self.runs, self.varies = [[]], []
        for kind, seg in segs:
            if kind == "const":
                self.runs[-1].extend(seg)
            else:
                self.varies.append(seg)
                self.runs.append([])


class BatchPlan:
    """What does not change between evaluations of one chain: templates, index arrays, the
    parameter → (frame, local vector) map; plus the per-e constants of the last e."""

    def __init__(self, chain):
        P = self.P = chain.num_parameters
        # one tool: trunk and branch are one path; several: the trunk once, then each branch
        self.merged = len(chain._branch_segs) == 1
        self.paths = ([_Path(chain._trunk_segs + chain._branch_segs[0])] if self.merged else
                      [_Path(chain._trunk_segs)] + [_Path(s) for s in chain._branch_segs])
        runs = [r for p in self.paths for r in p.runs]
        self.run_start = np.cumsum([0] + [len(p.runs) for p in self.paths])
        R, L = len(runs), max(1, max(len(r) for r in runs))
        self.L = L
        A = np.broadcast_to(np.eye(4), (R, L, 4, 4)).copy()
        B = np.zeros((R, L, 3, 4, 4))                 # B_c, B_s, B_t
        self.c_const = np.zeros((R, L))
        self.c_E = np.zeros((R * L, P))                # value = const + E·e
        # parameters inside runs: (k, run, slot, axis, rot)
        run_params = []
        for r, run in enumerate(runs):
            for m, op in enumerate(run):
                a, bc, bs, bt = _templates(op)
                A[r, m], B[r, m, 0], B[r, m, 1], B[r, m, 2] = a, bc, bs, bt
                self.c_const[r, m] = op.const
                for k, _ in op.params:
                    self.c_E[r * L + m, k] += 1.0
                    run_params.append((k, r, m, op.axis, op.kind == "R"))
        self.c_A_t = np.ascontiguousarray(A.transpose(1, 0, 2, 3))            # (L, R, 4, 4)
        self.c_B_t = np.ascontiguousarray(B.transpose(1, 0, 2, 3, 4)).reshape(L * R, 3, 16)
        self.c_const_t = np.ascontiguousarray(self.c_const.T).reshape(-1)
        self.c_E_t = np.ascontiguousarray(self.c_E.reshape(R, L, P).transpose(1, 0, 2)).reshape(
            L * R, P)
        self.run_params = run_params
        # configuration-dependent ops per path
        self.vary = []
        for p in self.paths:
            ops = p.varies
            n = len(ops)
            T = np.zeros((n, 4, 4, 4))                 # A, B_c, B_s, B_t per op
            for i, op in enumerate(ops):
                T[i] = np.stack(_templates(op))
            joint = np.array([op.joint for op in ops], int)
            one = np.zeros((n, P))
            feats = []                                 # (op index, k, feature)
            for i, op in enumerate(ops):
                for k, f in op.params:
                    if f == ONE:
                        one[i, k] += 1.0
                    else:
                        feats.append((i, k, f))
            self.vary.append({"T": T, "const": np.array([op.const for op in ops], float),
                              "joint": np.maximum(joint, 0), "has_joint": joint >= 0,
                              "one": one, "feats": feats,
                              "params": [(i, k, op.axis, op.kind == "R")
                                         for i, op in enumerate(ops) for k, _ in op.params]})
        # which path's frames each parameter's op lives in, and its slot in the local vectors
        self._param_layout()
        self.feature_params = sorted({(k, f) for v in self.vary for _i, k, f in v["feats"]})
        rot = np.zeros(P)
        prismatic = []
        for lay in self.layout:
            rot[lay["k"]] = lay["rot"]
            prismatic += list(lay["k"][~lay["rot"]])
        self.rot_flag, self.prismatic = rot, np.array(sorted(prismatic), int)
        self.prismatic_mask = np.zeros(P, bool)
        self.prismatic_mask[self.prismatic] = True
        self._cached = (None, None)          # (e bytes, constants): one attribute, thread-safe
        self._scratch = threading.local()

    def _buffer(self, name: str, shape: tuple) -> np.ndarray:
        """A work array of this thread, reused between evaluations of the same shape (fresh
        large arrays cost page faults that dominated the kernel at N ≥ 1000); never returned
        to a caller."""
        bufs = self._scratch.__dict__
        a = bufs.get(name)
        if a is None or a.shape != shape:
            a = bufs[name] = np.empty(shape)
        return a

    def _param_layout(self):
        """Per path: frame index f (0..m) and two local-vector columns (axis, origin) per
        parameter; the local vectors of run parameters depend on e (filled in per e)."""
        self.layout = []
        for pi, p in enumerate(self.paths):
            m = len(p.varies)
            cols = [0] * (m + 1)
            ks, frame, ca, co, rot = [], [], [], [], []
            fixed_vecs = []                            # (frame, column, 4-vector) for vary params
            run_slots = []                             # (frame, col_axis, col_origin, run, slot, axis)
            for i, k, axis, r in self.vary[pi]["params"]:
                f = i                                   # frame before vary op i+1 is F_i
                u = np.zeros(4)
                u[axis] = 1.0
                o = np.array([0.0, 0.0, 0.0, 1.0])
                fixed_vecs += [(f, cols[f], u), (f, cols[f] + 1, o)]
                ks.append(k), frame.append(f), ca.append(cols[f]), co.append(cols[f] + 1)
                rot.append(r)
                cols[f] += 2
            r0 = self.run_start[pi]
            for k, run, slot, axis, r in self.run_params:
                if not r0 <= run < r0 + m + 1:
                    continue
                f = run - r0                            # the frame at the end of run f is F_f
                run_slots.append((f, cols[f], cols[f] + 1, run, slot, axis, k))
                ks.append(k), frame.append(f), ca.append(cols[f]), co.append(cols[f] + 1)
                rot.append(r)
                cols[f] += 2
            width = max(1, max(cols))
            local0 = np.zeros((m + 1, 4, width))
            for f, col, vec in fixed_vecs:
                local0[f, :, col] = vec
            for f, _ca, c_origin, *_ in run_slots:
                local0[f, 3, c_origin] = 1.0
            rs = (tuple(np.array(x, int) for x in zip(*run_slots)) if run_slots else None)
            # the dense form: rows 4f..4f+3 of column k (axis) and P + k (origin) of parameter k
            dense0 = np.zeros((4 * (m + 1), 2 * self.P))
            for (f, _c, vec), k in zip(fixed_vecs[::2], ks):
                dense0[4 * f:4 * f + 4, k] = vec
                dense0[4 * f + 3, self.P + k] = 1.0
            for f, *_x, k in run_slots:
                dense0[4 * f + 3, self.P + k] = 1.0
            rows3 = None if rs is None else 4 * rs[0][:, None] + np.arange(3)
            self.layout.append({"local0": local0, "rs": rs, "dense0": dense0, "rows3": rows3, "k": np.array(ks, int), "frame": np.array(frame, int),
                                "ca": np.array(ca, int), "co": np.array(co, int),
                                "rot": np.array(rot, bool), "width": width,
                                "fixed": fixed_vecs, "run_slots": run_slots})

    # ------------------------------------------------------------------ per e
    def constants(self, e: np.ndarray):
        """Run products, the G_i templates and the local vectors for parameter vector e
        (cached for the last e)."""
        key = e.tobytes()
        cached_key, cached = self._cached
        if cached_key == key:
            return cached
        R, L = self.c_const.shape
        v = self.c_const_t + self.c_E_t @ e                                  # (L·R,), slot-major
        basis = np.empty((L * R, 1, 3))
        np.cos(v, out=basis[:, 0, 0])
        np.sin(v, out=basis[:, 0, 1])
        basis[:, 0, 2] = v
        M = (basis @ self.c_B_t).reshape(L, R, 4, 4)
        M += self.c_A_t
        Qt = np.empty((L + 1, R, 4, 4))      # prefix products Qt[m] = M[0]·…·M[m−1], all runs
        Qt[0] = np.eye(4)
        for m in range(L):
            np.matmul(Qt[m], M[m], out=Qt[m + 1])
        C = Qt[L]
        Rt = np.swapaxes(C[:, :3, :3], 1, 2)
        out = []
        for pi, p in enumerate(self.paths):
            r0 = self.run_start[pi]
            m = len(p.varies)
            Cp = C[r0:r0 + m + 1]
            lay = self.layout[pi]
            dense = lay["dense0"].copy()
            local = None
            rs = lay["rs"]
            if rs is not None:
                # each run parameter's op axis and origin in the frame at the end of its run
                f, c_axis, c_origin, run, slot, axis, k = rs
                Qm = Qt[slot, run]                              # (n, 4, 4)
                vecs = np.empty((len(run), 3, 2))
                vecs[:, :, 0] = Qm[np.arange(len(run)), :3, axis]
                vecs[:, :, 1] = Qm[:, :3, 3] - C[run, :3, 3]
                vecs = Rt[run] @ vecs                           # (n, 3, 2)
                dense[lay["rows3"], k[:, None]] = vecs[:, :, 0]
                dense[lay["rows3"], self.P + k[:, None]] = vecs[:, :, 1]
                if not self.merged:
                    local = lay["local0"].copy()
                    local[f, :3, c_axis] = vecs[:, :, 0]
                    local[f, :3, c_origin] = vecs[:, :, 1]
            elif not self.merged:
                local = lay["local0"]
            Tv = self.vary[pi]["T"]
            G = Tv @ Cp[1:, None] if m else np.zeros((0, 4, 4, 4))   # (m, 4, 4, 4)
            out.append({"C0": Cp[0], "G": G, "local": local, "dense": dense})
        self._cached = (key, out)
        return out

    # ------------------------------------------------------------------ per batch
    def evaluate(self, q: np.ndarray, e: np.ndarray, features: dict, jacobian: bool):
        """Tool frames X (N, K, 4, 4) and, with ``jacobian``, J (N, K, 6, P); see
        :meth:`OpChain.evaluate`."""
        with ONE_THREAD_BLAS:
            consts = self.constants(e)
            if self.merged:
                return self._evaluate_one(q, e, features, jacobian, consts[0])
            return self._evaluate_tree(q, e, features, jacobian, consts)

    def _evaluate_tree(self, q, e, features, jacobian, consts):
        """Several tools: the trunk once, then each branch from the trunk's end frame."""
        N = len(q)
        trunk_frames = self._frames(0, q, e, features, consts[0], None)
        trunk_vecs = self._vectors(0, trunk_frames, consts[0]) if jacobian else None
        Xs, Js = [], []
        for b in range(1, len(self.paths)):
            frames = self._frames(b, q, e, features, consts[b], trunk_frames[-1])
            X = frames[-1]
            Xs.append(X)
            if jacobian:
                J6 = np.zeros((6, self.P, N))
                p_end = X[:, :3, 3].T                        # (3, N)
                self._screw(J6, trunk_vecs, p_end)
                self._screw(J6, self._vectors(b, frames, consts[b]), p_end)
                for k, f in self.feature_params:
                    J6[:, k, :] *= features[f][None, :]
                Js.append(J6)
        X = np.stack(Xs, axis=1)
        if not jacobian:
            return X, None
        J = np.stack(Js, axis=0)                             # (K, 6, P, N)
        return X, np.ascontiguousarray(J.transpose(3, 0, 1, 2))

    def _evaluate_one(self, q, e, features, jacobian, c):
        """One tool (trunk and branch one path): frames side by side (N, 4, m+1, 4), so that
        every parameter's axis and origin come from one matrix product with the dense local
        vectors, already in parameter order."""
        N, P = len(q), self.P
        m = len(self.vary[0]["const"])
        Fs = self._buffer("Fs", (N, 4, m + 1, 4))
        Fs[:, :, 0, :] = c["C0"]
        if m:
            G = self._g(0, q, e, features, c)
            for i in range(m):
                np.matmul(Fs[:, :, i, :], G[i], out=Fs[:, :, i + 1, :])
        X = Fs[:, :, m, :].copy()           # a copy: Fs is this thread's scratch buffer
        if not jacobian:
            return X[:, None], None
        J = np.empty((N, 6, P))
        F2 = Fs.reshape(N * 4, 4 * (m + 1))
        for s in range(0, N, CHUNK):        # blocks of configurations: work arrays stay in cache
            n = min(CHUNK, N - s)
            res = self._buffer("res", (n * 4, 2 * P))
            np.matmul(F2[4 * s:4 * (s + n)], c["dense"], out=res)
            res = res.reshape(n, 4, 2 * P)
            W, O = res[:, :3, :P], res[:, :3, P:]
            d = np.subtract(X[s:s + n, :3, 3, None], O, out=self._buffer("d", (n, 3, P)))
            a, b = self._buffer("a", (n, P)), self._buffer("b", (n, P))
            Jc = J[s:s + n]
            for row, (i, j) in enumerate(((1, 2), (2, 0), (0, 1))):
                np.multiply(W[:, i], d[:, j], out=a)
                np.multiply(W[:, j], d[:, i], out=b)
                np.subtract(a, b, out=Jc[:, row])
            np.multiply(W, self.rot_flag, out=Jc[:, 3:])
            if self.prismatic.size:
                np.copyto(Jc[:, :3], W, where=self.prismatic_mask)
        for k, f in self.feature_params:
            J[:, :, k] *= features[f][:, None]
        return X[:, None], J[:, None]

    def _g(self, pi, q, e, features, c):
        """G_i = V_i · C_i (m, N, 4, 4) of path ``pi`` for the configurations q."""
        N = len(q)
        vd = self.vary[pi]
        m = len(vd["const"])
        V = vd["const"][:, None] + np.where(vd["has_joint"][:, None], q.T[vd["joint"]], 0.0)
        if vd["one"].any():
            V = V + (vd["one"] @ e)[:, None]
        for i, k, f in vd["feats"]:
            V[i] = V[i] + features[f] * e[k]
        basis = self._buffer(f"basis{pi}", (m, N, 4))
        basis[..., 0] = 1.0
        np.cos(V, out=basis[..., 1])
        np.sin(V, out=basis[..., 2])
        basis[..., 3] = V
        G = self._buffer(f"G{pi}", (m, N, 16))
        np.matmul(basis, c["G"].reshape(m, 4, 16), out=G)
        return G.reshape(m, N, 4, 4)

    def _frames(self, pi, q, e, features, c, start):
        """F_0 … F_m (m + 1, N, 4, 4) of path ``pi`` from ``start`` (None: the root frame)."""
        N = len(q)
        vd = self.vary[pi]
        m = len(vd["const"])
        F = np.empty((m + 1, N, 4, 4))
        if start is None:
            F[0] = c["C0"]
        else:
            np.matmul(start, c["C0"], out=F[0])
        if not m:
            return F
        G = self._g(pi, q, e, features, c)
        for i in range(m):
            np.matmul(F[i], G[i], out=F[i + 1])
        return F

    def _vectors(self, pi, F, c):
        """World axis W and origin O (3, P_path, N) of every parameter of path ``pi``."""
        lay = self.layout[pi]
        if not len(lay["k"]):
            return None
        res = np.matmul(F, c["local"][:, None])               # (m+1, N, 4, width)
        res = res.transpose(0, 3, 2, 1)                       # (m+1, width, 4, N)
        W = res[lay["frame"], lay["ca"], :3]                  # (P_path, 3, N)
        O = res[lay["frame"], lay["co"], :3]
        return lay, W, O

    @staticmethod
    def _screw(J6, vecs, p_end):
        """Fill J6 (6, P, N) columns of one path's parameters: revolute [ω × (p_end − o); ω],
        prismatic [u; 0]; ``vecs`` from :meth:`_vectors`, ``p_end`` (3, N)."""
        if vecs is None:
            return
        lay, W, O = vecs
        d = p_end[None] - O
        k, rot = lay["k"], lay["rot"]
        r = rot[:, None]
        J6[0, k] = np.where(r, W[:, 1] * d[:, 2] - W[:, 2] * d[:, 1], W[:, 0])
        J6[1, k] = np.where(r, W[:, 2] * d[:, 0] - W[:, 0] * d[:, 2], W[:, 1])
        J6[2, k] = np.where(r, W[:, 0] * d[:, 1] - W[:, 1] * d[:, 0], W[:, 2])
        J6[3:, k] = np.where(r[:, None], W, 0.0).transpose(1, 0, 2)
