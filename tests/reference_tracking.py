"""A slow, plain-Python statement of the ``tracking`` recognizer's math, for checking the kernel.

One frame at a time, with Python objects and numpy vectors; with ``prune=False`` every track
spawned is followed until it ends. The compiled filter (``shared/recognition/tracking_kernels.py``)
must give the same probabilities, phases and mixing points on small inputs (tests/shared/
test_tracking.py). The model is described in docs/recognition.md ("The tracking model").

A track's parameters θ = (c_1..c_K, δρ) are the mixture-space coefficients of its variation and
the offset of its log-rate from a linearization point ρ: its phase at time t is φ = (t − t0) e^ρ
and its predicted angles μ(φ) + B(φ) c + v(φ) φ δρ, with v = μ' + B' ĉ the phase velocity at the
current estimate. The evidence about θ is the quadratic
−½ (c − 2 bᵀθ + θᵀAθ) (Gaussian prior included), so the track's marginal likelihood is closed-form
and moving the linearization point only re-expresses the quadratic.

Usage::

    ref = ReferenceTracker(StaticModel.build(prims, TrackingOptions()))
    out = ref.run(frames, times)       # dict of (T, k) arrays
"""

from __future__ import annotations

import math

import numpy as np

from shared.recognition.tracking_model import CONTEXT_LEVELS, CONTEXT_STEP_DEG, REST_SLOTS, StaticModel

NEG = -1e300
MEDIAN_ABS_TO_SIGMA = 0.6744897501960817 * math.sqrt(6.0)  # median |x_t − 2x_{t−1} + x_{t−2}| = this × σ
NOISE_TIME_S = 1.0  # the noise estimate forgets with this time constant
NOISE_MAX_DEG = 5.0
RATE_HOP = 0.02  # re-linearize the rate when its estimate moved this far (log units)
MIXING_MIN_PROBABILITY = 0.01  # mixing parameters and duration are reported above this probability


def logsumexp(values) -> float:
    vals = [v for v in values if v > NEG / 2]
    if not vals:
        return NEG
    m = max(vals)
    return m + math.log(sum(math.exp(v - m) for v in vals))


def context_extra(level: int) -> float:
    """The extra spread (rad) of held DOFs at a context level."""
    return 0.0 if level == 0 else math.radians(CONTEXT_STEP_DEG) * 2.0 ** (level - 1)


def context_level(extra: float) -> int:
    """The level whose spread is nearest (in log) to ``extra`` rad."""
    step = math.radians(CONTEXT_STEP_DEG)
    if extra < step / math.sqrt(2.0):
        return 0
    return min(int(math.floor(math.log2(extra / step) + 0.5)) + 1, CONTEXT_LEVELS - 1)


class Track:
    def __init__(self, prim: int, t0: float, logw: float, rho: float, lam: np.ndarray) -> None:
        self.prim, self.t0 = prim, t0
        self.rho = rho  # linearization point of the log-rate
        self.A = np.diag(lam).astype(float)
        self.b = np.zeros(lam.shape[0])
        self.c = 0.0
        self.logw = logw + 0.5 * float(np.sum(np.log(lam)))  # everything that does not depend on θ
        self.theta = np.zeros(lam.shape[0])
        self.per_dof = None  # joint=False: per-DOF (A, b, c)
        self.level_ctx = 0

    def log_ml(self) -> float:
        if self.per_dof is None:
            return -0.5 * (self.c - float(self.b @ np.linalg.solve(self.A, self.b))) - 0.5 * np.linalg.slogdet(self.A)[1]
        return sum(-0.5 * (c - float(b @ np.linalg.solve(A, b))) - 0.5 * np.linalg.slogdet(A)[1]
                   for A, b, c in self.per_dof)

    def total(self) -> float:
        return self.logw + self.log_ml()

    def shift(self, delta: np.ndarray) -> None:
        """Re-express the quadratic(s) about a linearization point moved by delta."""
        def moved(A, b, c):
            return b - A @ delta, c - 2.0 * float(b @ delta) + float(delta @ A @ delta)
        self.b, self.c = moved(self.A, self.b, self.c)
        self.theta = self.theta - delta
        if self.per_dof is not None:
            self.per_dof = [(A, *moved(A, b, c)) for A, b, c in self.per_dof]


class ReferenceTracker:
    def __init__(self, model: StaticModel, prune: bool = False) -> None:
        self.m = model
        self.o = model.options
        self.prune = prune
        self.k = len(model.prims)
        self.reset()

    def reset(self) -> None:
        # rest[g][i]: at rest for i frames (i < REST_SLOTS − 1) or held (the last slot); at the
        # start of a stream the rest, if any, counts as held
        n = len(self.m.body.groups) + 1
        self.rest = [[NEG] * (REST_SLOTS - 1) + [-math.log(n)] for _ in self.m.body.groups]
        self.returning = [NEG] * len(self.m.body.groups)
        self.other = -math.log(n)
        self.after = [NEG] * self.k
        self.after_pose: list = [None] * self.k
        self.after_t = [0.0] * self.k
        self.after_level = [0] * self.k
        self.tracks: list[Track] = []
        self.t_prev: float | None = None
        self.x_prev: np.ndarray | None = None
        self.hist: list[np.ndarray] = []
        self.noise_var = 0.0
        self.noise_init = False

    # ------------------------------------------------------------------ pieces of the model
    def log_floor(self) -> float:
        return math.log(self.o.outlier_probability) if self.o.tolerance else NEG

    @staticmethod
    def gauss(x: float, mu: float, var: float, log_other: float) -> float:
        """log N(x; mu, var) − log p_other: one DOF's evidence for a state against 'other motion'."""
        return -0.5 * (x - mu) ** 2 / var - 0.5 * math.log(2 * math.pi * var) - log_other

    def log_still(self, x: np.ndarray, dofs, dt: float, nvar: float) -> float:
        """log P(the body did not move since the previous frame), soft: DOFs that moved less than
        still_sigmas × σ_v cost nothing, beyond it ½ (v²/σ_v² − still_sigmas²), with
        σ_v² = (still_speed × dt)² + 2 noise²."""
        if self.x_prev is None or dt <= 0.0:
            return 0.0
        var = (math.radians(self.o.still_speed_deg_s) * dt) ** 2 + 2.0 * nvar
        c2 = self.o.still_sigmas**2
        return -sum(max(0.0, 0.5 * ((x[d] - self.x_prev[d]) ** 2 / var - c2)) for d in dofs)

    def returning_evidence(self, x: np.ndarray, group, nvar: float, dt: float) -> float:
        """Returning to the rest posture: each DOF's offset from it shrinks by the same fraction
        s ∈ [0, e^(−dt / return_time)] since the previous frame (s fitted by least squares); the
        offset's tracking tolerance grows like a moving DOF's."""
        v = group.values
        off = np.array([x[d] for d in group.dofs]) - v
        if self.x_prev is None:
            prev, s = np.zeros_like(off), 0.0
        else:
            prev = np.array([self.x_prev[d] for d in group.dofs]) - v
            den = float(prev @ prev)
            s_max = math.exp(-dt / self.o.return_time_s)
            s = min(max(float(prev @ off) / den, 0.0), s_max) if den > 0.0 else 0.0
        g = []
        for i, d in enumerate(group.dofs):
            var = self.held(d, nvar) + s * s * float(self.m.body.noise_gain[d]) ** 2 * nvar
            if self.o.tolerance:
                var += min(self.o.tracking_gain * abs(off[i]), math.radians(self.o.tracking_max_deg)) ** 2
            g.append(self.gauss(off[i], s * prev[i], var, self.m.log_other[d]))
        return self.robust(g)

    def budget(self, count: int) -> int:
        """How many of ``count`` scored DOFs may be outliers in one frame."""
        return int(self.o.outlier_fraction * count) if self.o.tolerance else 0

    def robust(self, g: list[float]) -> float:
        """Σ g, where the worst DOFs (up to the budget) cost the outlier floor instead."""
        floor = self.log_floor()
        excess = sorted((floor - v for v in g if v < floor), reverse=True)
        return sum(g) + sum(excess[: self.budget(len(g))])

    def noise(self, x: np.ndarray, dt: float) -> float:
        """Joint-noise variance: fixed, or the running robust estimate from second differences."""
        if not self.o.tolerance:
            return 0.0
        if self.o.noise_deg is not None:
            return math.radians(self.o.noise_deg) ** 2
        if self.m.body.joints == 0:
            return 0.0  # no joint column to estimate it from (a vocabulary seen only through features)
        self.hist = (self.hist + [x[: self.m.body.joints].copy()])[-3:]
        if len(self.hist) == 3:
            med = float(np.median(np.abs(self.hist[2] - 2 * self.hist[1] + self.hist[0])))
            v = (med / MEDIAN_ABS_TO_SIGMA) ** 2
            if not self.noise_init:
                self.noise_var, self.noise_init = v, True
            else:
                self.noise_var += min(1.0, dt / NOISE_TIME_S) * (v - self.noise_var)
        return min(self.noise_var, math.radians(NOISE_MAX_DEG) ** 2)

    def held(self, d: int, nvar: float) -> float:
        """Variance of column d held at rest: its hold variance plus the joint noise it sees."""
        return float(self.m.body.hold_var[d]) + float(self.m.body.noise_gain[d]) ** 2 * nvar

    @staticmethod
    def template(pm, phi: float) -> np.ndarray:
        """Channels (j, 2K + 3) at phase phi, linear in between the phase grid points; beyond the
        ends the end postures, not moving."""
        tab = pm.templates.table
        g = tab.shape[0] - 1
        if phi <= 0.0 or phi >= 1.0:
            ch = tab[0 if phi <= 0.0 else g].copy()
            k = pm.templates.components
            ch[:, k + 1: 2 * k + 2] = 0.0
            return ch
        pos = phi * g
        i = min(int(math.floor(pos)), g - 1)
        f = pos - i
        return (1.0 - f) * tab[i] + f * tab[i + 1]

    @staticmethod
    def prior(pm, dt: float) -> tuple[np.ndarray, float]:
        """Prior precisions of θ (the coefficients' variances over the adverb box, a uniform log-rate
        range) and the prior mean log-rate."""
        width_rho = max(pm.rate_hi - pm.rate_lo, 1e-6)
        lam = np.concatenate([1.0 / pm.templates.prior_var, [12.0 / width_rho**2]])
        return lam, 0.5 * (pm.rate_lo + pm.rate_hi)

    # ------------------------------------------------------------------ one frame
    def step(self, x: np.ndarray, t: float) -> dict:
        o, m = self.o, self.m
        dt = 0.0 if self.t_prev is None else t - self.t_prev
        self.t_prev = t
        nvar = self.noise(x, dt)
        groups = m.body.groups
        k_group = [sum(1 for g in m.body.group if g == gi) for gi in range(len(groups))]
        # Continuous-time transitions over dt: a state left at total rate R stays with e^(−R dt)
        # and goes to each destination in proportion to its rate.
        r_rest = o.onset_rate_hz + o.rest_leave_rate_hz
        leave_rest = -math.expm1(-r_rest * dt)
        p_on = o.onset_rate_hz / r_rest * leave_rest  # rest → a movement of its group
        p_ro = o.rest_leave_rate_hz / r_rest * leave_rest  # rest → other
        r_ret = o.settle_rate_hz + o.rest_leave_rate_hz
        leave_ret = -math.expm1(-r_ret * dt)
        p_settle = o.settle_rate_hz / r_ret * leave_ret  # returning → rest
        p_reto = o.rest_leave_rate_hz / r_ret * leave_ret  # returning → other
        p_or = -math.expm1(-o.rest_enter_rate_hz * dt)  # other → returning
        p_ao = -math.expm1(-o.after_rate_hz * dt)  # after → returning
        lg = lambda v: math.log(v) if v > 0 else NEG  # noqa: E731
        rest_e = [self.robust([self.gauss(x[d], v, self.held(d, nvar), m.log_other[d])
                               for d, v in zip(g.dofs, g.values)]) for g in groups]
        ctx_cache: dict = {}

        def ctx(i: int, level: int) -> list[float]:
            """Primitive i's held DOFs' evidence at a context level, one value per DOF."""
            if (i, level) not in ctx_cache:
                ctx_cache[i, level] = [self.gauss(x[d], v, self.held(d, nvar) + context_extra(level) ** 2, m.log_other[d])
                                       for d, v in zip(m.body.context[i], m.body.context_values[i])]
            return ctx_cache[i, level]

        # ---- transitions (from the previous frame's normalized weights)
        prev_rest, prev_other, prev_after = [list(r) for r in self.rest], self.other, list(self.after)
        prev_ret = list(self.returning)
        moving = dt > 0
        ng = len(groups)
        hold_frames = min(max(int(math.ceil(o.rest_hold_s / dt - 1e-9)), 0), REST_SLOTS - 1) if moving else 0
        new_rest, new_ret = [], []
        for gi in range(ng):
            old = prev_rest[gi]
            slots = [NEG] * REST_SLOTS
            ret = prev_ret[gi]
            held_frames = hold_frames if groups[gi].held else 0  # people do not hold still first
            if moving:  # a still frame ages every rest slot by a frame (held from held_frames on);
                # motion sends the rest back to its first slot
                still = self.log_still(x, groups[gi].dofs, dt, nvar) if groups[gi].held else 0.0
                moved = math.log(-math.expm1(still)) if still < 0.0 else NEG
                first = REST_SLOTS - 1 if held_frames == 0 else 0
                for i, w in enumerate(old):
                    age = min(i + 1, REST_SLOTS - 1)
                    age = REST_SLOTS - 1 if age >= held_frames else age
                    slots[age] = logsumexp([slots[age], w - r_rest * dt + still])
                    slots[first] = logsumexp([slots[first], w - r_rest * dt + moved])
                slots[first] = logsumexp([slots[first], prev_ret[gi] + lg(p_settle)])
                after_in = [prev_after[i] + lg(p_ao) for i in range(self.k) if m.body.group[i] == gi]
                ret = logsumexp([prev_ret[gi] - r_ret * dt, prev_other + lg(p_or / ng)] + after_in)
            else:
                slots = list(old)
            new_rest.append(slots)
            new_ret.append(ret)
        if moving:
            new_other = logsumexp([prev_other - o.rest_enter_rate_hz * dt] + [logsumexp(r) + lg(p_ro) for r in prev_rest]
                                  + [r + lg(p_reto) for r in prev_ret])
        else:
            new_other = prev_other
        new_after = [a - o.after_rate_hz * dt if a > NEG / 2 else NEG for a in prev_after]
        alive = []
        for tr in self.tracks:  # a track past its end hands its weight to its primitive's after state
            pm = m.prims[tr.prim]
            s = pm.templates.components
            rho_hat = tr.rho + tr.theta[s]
            margin = math.log(1.0 + o.duration_limit)
            if not pm.rate_lo - margin <= rho_hat <= pm.rate_hi + margin:
                continue  # a duration far outside the primitive's: not this movement

            # A movement lasts until the first frame at or past its end (the controller's 'finished').
            if (t - tr.t0 - dt) * math.exp(rho_hat) >= 1.0 + 1e-9:
                i, w = tr.prim, tr.total()
                if new_after[i] <= NEG / 2 or w > new_after[i]:
                    ch = self.template(pm, 1.0)
                    self.after_pose[i] = ch[:, 0] + ch[:, 1:1 + s] @ tr.theta[:s]
                    self.after_t[i] = tr.t0 + math.exp(-rho_hat)
                    self.after_level[i] = tr.level_ctx
                new_after[i] = logsumexp([new_after[i], w])
            else:
                alive.append(tr)
        self.tracks = alive
        if moving:  # one new track per primitive, from rest (or from anywhere with rest off)
            for i, pm in enumerate(m.prims):
                gi = m.body.group[i]
                held, early = prev_rest[gi][-1], logsumexp(prev_rest[gi][:-1])
                src = logsumexp([held, early + lg(o.early_onset_factor)])
                if not o.rest:
                    src = logsumexp([logsumexp(r) for r in prev_rest] + prev_ret + [prev_other] + prev_after)
                if src <= NEG / 2:
                    continue
                logw = src + lg(p_on / k_group[gi])
                if self.prune and logw <= -o.beam:
                    continue
                lam, rho0 = self.prior(pm, dt)
                tr = Track(i, t, logw, rho0, lam)
                if not o.joint:
                    j = len(m.body.own[i])
                    tr.per_dof = [(np.diag(lam).astype(float), np.zeros(lam.shape[0]), 0.0) for _ in range(j)]
                    tr.logw += 0.5 * float(np.sum(np.log(lam))) * (j - 1)
                self.tracks.append(tr)
        # ---- emissions
        for gi in range(ng):
            new_rest[gi] = [w + rest_e[gi] if w > NEG / 2 else NEG for w in new_rest[gi]]
            if new_ret[gi] > NEG / 2:
                new_ret[gi] += self.returning_evidence(x, groups[gi], nvar, dt)
        for i in range(self.k):
            if new_after[i] > NEG / 2:
                spread = math.radians(o.after_speed_deg_s) * max(t - self.after_t[i], 0.0)
                new_after[i] += self.robust(ctx(i, self.after_level[i]) + [
                    self.gauss(x[d], mu, self.held(d, nvar) + (spread * float(m.body.noise_gain[d])) ** 2, m.log_other[d])
                    for d, mu in zip(m.body.own[i], self.after_pose[i])])
        for tr in self.tracks:
            self.update_track(tr, x, t, nvar, ctx)
        # ---- normalize, prune, move linearization points
        z = logsumexp([w for r in new_rest for w in r] + new_ret + [new_other] + new_after
                      + [tr.total() for tr in self.tracks])
        self.rest = [[w - z if w > NEG / 2 else NEG for w in r] for r in new_rest]
        self.returning = [w - z if w > NEG / 2 else NEG for w in new_ret]
        self.other = new_other - z
        self.after = [a - z if a > NEG / 2 else NEG for a in new_after]
        for tr in self.tracks:
            tr.logw -= z
        if self.prune:
            self.tracks = [tr for tr in self.tracks if tr.total() > -o.beam]
            if len(self.tracks) > o.max_tracks:
                self.tracks = sorted(self.tracks, key=lambda tr: -tr.total())[: o.max_tracks]
        for tr in self.tracks:
            self.relinearize(tr)
        self.x_prev = x.copy()
        return self.outputs(t)

    def update_track(self, tr: Track, x: np.ndarray, t: float, nvar: float, ctx) -> None:
        o, m = self.o, self.m
        floor = self.log_floor()
        pm = m.prims[tr.prim]
        k = pm.templates.components
        rate = math.exp(tr.rho)
        phi = (t - tr.t0 - o.response_delay_s) * rate  # where the body is on the plan
        ch = self.template(pm, phi)
        own = m.body.own[tr.prim]
        start = pm.templates.table[0, :, 0]
        rows = []  # per own DOF: regressors, residual, weight, predicted evidence
        moved_sq = 0.0
        for jd, d in enumerate(own):
            mu, basis, dmu, dbasis, resid = ch[jd, 0], ch[jd, 1:1 + k], ch[jd, k + 1], ch[jd, k + 2:2 * k + 2], ch[jd, -1]
            speed = dmu + float(dbasis @ tr.theta[:k])  # dq/dφ at the current estimate
            J = np.concatenate([basis, [phi * speed]])
            q_hat = mu + float(basis @ tr.theta[:k])
            moved_sq += (q_hat - start[jd]) ** 2
            if pm.people:  # the data's own tolerance (in resid), and the joint noise as it reaches the feature
                var = resid + float(m.body.noise_gain[d]) ** 2 * nvar
            else:
                var = self.held(d, nvar)
                if o.tolerance:
                    var += min(o.tracking_gain * abs(q_hat - start[jd]), math.radians(o.tracking_max_deg)) ** 2
                    var += (o.timing_jitter_s * rate * speed) ** 2 + resid
            r = x[d] - mu
            e = r - float(J @ tr.theta)  # the outlier test: this DOF against the current estimate
            rows.append((J, r, 1.0 / var, self.gauss(e, 0.0, var, m.log_other[d])))
        extra = o.context_gain * math.sqrt(moved_sq / max(len(own), 1)) if o.tolerance and not pm.people else 0.0
        tr.level_ctx = context_level(extra)
        held = ctx(tr.prim, tr.level_ctx)
        # This frame's outliers: the DOFs (own or held) furthest below the floor, within the budget.
        cand = sorted([(floor - g, "own", jd) for jd, (_, _, _, g) in enumerate(rows) if g < floor]
                      + [(floor - g, "ctx", i) for i, g in enumerate(held) if g < floor],
                      reverse=True)[: self.budget(len(own) + len(held))]
        out_own = {i for _, kind, i in cand if kind == "own"}
        tr.logw += sum(held) + sum(ex for ex, kind, _ in cand if kind == "ctx")
        for jd, (J, r, w, _) in enumerate(rows):
            if jd in out_own:
                tr.logw += floor
                continue
            tr.logw += 0.5 * math.log(w / (2 * math.pi)) - m.log_other[own[jd]]
            if tr.per_dof is not None:
                A, b, c = tr.per_dof[jd]
                tr.per_dof[jd] = (A + w * np.outer(J, J), b + w * J * r, c + w * r * r)
            tr.A = tr.A + w * np.outer(J, J)  # joint statistics: they steer the linearization point
            tr.b = tr.b + w * J * r
            tr.c += w * r * r
        tr.theta = np.linalg.solve(tr.A, tr.b)

    def relinearize(self, tr: Track) -> None:
        """Move the rate's linearization point to the estimate when it has drifted."""
        k = self.m.prims[tr.prim].templates.components
        if abs(tr.theta[k]) > RATE_HOP:
            delta = np.zeros(k + 1)
            delta[k] = tr.theta[k]
            tr.rho += tr.theta[k]
            tr.shift(delta)

    def outputs(self, t: float) -> dict:
        k = self.k
        mass = [NEG] * k
        best: list = [None] * k
        for tr in self.tracks:
            w = tr.total()
            mass[tr.prim] = logsumexp([mass[tr.prim], w])
            if best[tr.prim] is None or w > best[tr.prim][0]:
                best[tr.prim] = (w, tr)
        none = logsumexp([w for r in self.rest for w in r] + self.returning + [self.other] + self.after)
        prob = [math.exp(v) if v > NEG / 2 else 0.0 for v in mass]
        llr = [max(mass[i], -745.0) - logsumexp([none] + [mass[j] for j in range(k) if j != i]) for i in range(k)]
        bias = list(self.o.bias) or [0.0] * k
        scores = [mass[i] + bias[i] if mass[i] > NEG / 2 else NEG for i in range(k)]
        top = int(np.argmax(scores))
        decision = [False] * k
        decision[top] = scores[top] > none
        phase, mixing, duration = [0.0] * k, [None] * k, [math.nan] * k
        for i in range(k):
            if best[i] is not None:
                tr = best[i][1]
                tpl = self.m.prims[i].templates
                s = tpl.components
                rho_hat = tr.rho + tr.theta[s]
                phase[i] = min(max((t - tr.t0) * math.exp(rho_hat), 0.0), 1.0)
                if prob[i] >= MIXING_MIN_PROBABILITY:
                    mixing[i] = tpl.adverbs_of(tr.theta[:s])
                    duration[i] = math.exp(-rho_hat)
        return dict(probability=prob, llr=llr, decision=decision, phase=phase, mixing=mixing,
                    duration=duration, tracks=len(self.tracks))

    def run(self, frames: np.ndarray, times: np.ndarray) -> dict:
        rows = [self.step(np.asarray(f, dtype=float), float(t)) for f, t in zip(frames, times)]
        s_max = max(pm.templates.grid_adverbs.shape[1] for pm in self.m.prims)
        mix = np.full((len(rows), self.k, s_max), np.nan)
        for r, row in enumerate(rows):
            for i, a in enumerate(row["mixing"]):
                if a is not None:
                    mix[r, i, : a.shape[0]] = a
        return dict(probability=np.array([r["probability"] for r in rows]),
                    log_likelihood_ratio=np.array([r["llr"] for r in rows]),
                    decision=np.array([r["decision"] for r in rows]),
                    phase=np.array([r["phase"] for r in rows]), mixing=mix,
                    duration=np.array([r["duration"] for r in rows]),
                    tracks=np.array([r["tracks"] for r in rows]))
