//! The swarm kernel's dual active-set method (docs/design.md §2.2) written out in WGSL for one N
//! and n: `qp_dual` of the swarm module. Its state — the active set's constraints in nN slots,
//! R of their Gram matrix, the multipliers, v = u − û per agent — is a set of named values
//! indexed only by numbers fixed when the module is written, so a driver keeps it in registers:
//! lavapipe moves every array indexed at run time to per-lane scratch memory, each access a loop
//! over the lanes, which made the method's earlier form (loops over arrays) slower than the
//! sweeps below N = 12 there.
//!
//! The method is the f32 twin of src/qp/dual.rs (Goldfarb–Idnani), in a form with no index
//! known only at run time: a constraint enters the first free slot (selects over the slots), a
//! drop clears its slot and R is built again, the slots packed, by Cholesky of their Gram
//! matrix (instead of Givens rotations, which move R's columns). A slot that is not in use is a
//! unit column of R, so every solve runs over all slots.
//!
//! Beyond nN = 32 the method's array form (shaders/qp_dual_arrays.wgsl) stands in: the same
//! method over arrays indexed by the active set, R kept and restored by Givens rotations after a
//! drop, code that grows like nN. A driver keeps its arrays in memory, slower than registers,
//! but it ends a solve in a few iterations at every N, where the sweeps alone leave many of a
//! jammed swarm's solves without an answer after their cap (docs/design.md §2.2).

use crate::dynamics::pair_list;
use std::fmt::Write;

/// The most slots (nN) for which the method is written out: N = 16 in dim 2, 10 in dim 3. Its
/// code grows like (nN)³ (the Cholesky factor of the slots' Gram matrix) and a driver's time to
/// build it faster still: lavapipe builds the swarm module of N = 16 (1.8 MB of WGSL, 1.3 MB of
/// it the method) in about 80 s, and half that N in 6 s.
pub const DUAL_MAX_SLOTS: usize = 32;

/// Whether the method is written out for `agents` agents in `dim` dimensions (else its array
/// form stands in).
pub fn written_out(agents: usize, dim: usize) -> bool {
    agents * dim <= DUAL_MAX_SLOTS
}

/// The method's caps a solve: 4(M + nN) + 16 iterations (the cpu twin's cap) and nN drops of
/// the warm start (each empties one of its nN slots); each is one pass of its one loop, so a
/// driver's loop limit leaves room for both beside the sweeps at every N it is written out for.
pub fn dual_caps(agents: usize, dim: usize) -> (u64, u64) {
    // M pairs, as the cpu twin counts its constraints.
    let (m, nv) = (pair_list(agents).len() as u64, (agents * dim) as u64);
    (4 * (m + nv) + 16, nv)
}

/// `qp_dual(tol)` for `agents` agents in `dim` dimensions: true with the answer's multipliers in
/// `gi_lam`, false when it stops without one (a cap, a constraint no step meets, round-off).
/// Reads the solve's per-pair terms (`gi_c`, `gi_r`, `gi_g2`) and the last step's multipliers
/// (`qp_lambda`, the warm start). Written out where it fits, else the array form, sized for nN
/// (the module builder writes out its loops over pairs and agents as it does the kernel's).
pub fn qp_dual_source(agents: usize, dim: usize) -> String {
    if !written_out(agents, dim) {
        return format!("const QP_NV: u32 = {}u;\n{ARRAYS_WGSL}", agents * dim);
    }
    Writer::new(agents, dim).function()
}

const ARRAYS_WGSL: &str = include_str!("../../../shaders/qp_dual_arrays.wgsl");

struct Writer {
    n: usize,
    d: usize,
    s: usize,
    pairs: Vec<(usize, usize)>,
    out: String,
}

/// `a - t0 - t1 - …` as one expression (left to right, as the twin sums).
fn minus(a: &str, terms: &[String]) -> String {
    let mut e = a.to_string();
    for t in terms {
        e.push_str(" - ");
        e.push_str(t);
    }
    e
}

/// `t0 + t1 + …`, or `0.0`.
fn sum(terms: &[String]) -> String {
    if terms.is_empty() {
        "0.0".into()
    } else {
        terms.join(" + ")
    }
}

impl Writer {
    fn new(n: usize, d: usize) -> Self {
        Writer { n, d, s: n * d, pairs: pair_list(n), out: String::new() }
    }

    fn line(&mut self, s: &str) {
        self.out.push_str(s);
        self.out.push('\n');
    }

    /// c_k·x over the components, x given per component.
    fn dot_slot(&self, k: usize, x: impl Fn(usize) -> String) -> String {
        (0..self.d).map(|e| format!("sc{k}_{e} * {}", x(e))).collect::<Vec<_>>().join(" + ")
    }

    /// All of `qp_dual`: the declarations, the warm start's fill, then one loop whose pass builds
    /// R again where asked (with the warm start's drops), looks for the entering constraint where
    /// there is none, and takes one iteration; then the multipliers per pair.
    fn function(mut self) -> String {
        let (s, m, n, d) = (self.s, self.pairs.len(), self.n, self.d);
        self.line("// g_aᵀg_b of two pairs (a_i, a_j), (b_i, b_j): ±1 for each agent they share.");
        self.line("fn gi_sign(ai: u32, aj: u32, bi: u32, bj: u32) -> f32 {");
        self.line("    return select(0.0, 1.0, ai == bi) - select(0.0, 1.0, ai == bj) - select(0.0, 1.0, aj == bi) + select(0.0, 1.0, aj == bj);");
        self.line("}");
        self.line("// Whether a slot is in use: it holds a pair (index below M).");
        self.line("fn gi_on(sid: u32) -> bool {");
        self.line(&format!("    return sid < {m}u;"));
        self.line("}");
        self.line("fn qp_dual(tol: ptr<function, array<f32, MAX_PAIRS>>) -> bool {");
        // The slots: pair (M where the slot is not in use), agents, c, r, μ; R by columns, 1/R_kk.
        for k in 0..s {
            let mut decl =
                format!("    var sid{k} = {m}u; var si{k} = 0u; var sj{k} = 0u; var sr{k} = 0.0; var smu{k} = 0.0;");
            for e in 0..d {
                write!(decl, " var sc{k}_{e} = 0.0;").unwrap();
            }
            for l in 0..k {
                write!(decl, " var r{l}_{k} = 0.0;").unwrap();
            }
            write!(decl, " var r{k}_{k} = 1.0; var iv{k} = 1.0; var st{k} = 0.0; var w{k} = 0.0; var y{k} = 0.0;")
                .unwrap();
            self.line(&decl);
        }
        for a in 0..n {
            let decl: String = (0..d).map(|e| format!(" var v{a}_{e} = 0.0; var z{a}_{e} = 0.0;")).collect();
            self.line(&format!("   {decl}"));
        }
        self.fill();
        let (cap, _) = dual_caps(n, d);
        self.line(&format!("    let cap = min({cap}u, QP_DUAL_ITERATIONS);"));
        self.line("    var warm = true;");
        self.line("    var refactor = true;");
        self.line("    var iterations = 0u;");
        self.line("    var drops = 0u;");
        self.line(&format!("    var pp = {m}u;"));
        let ent: String = (0..d).map(|e| format!(" var ec{e} = 0.0;")).collect();
        self.line(&format!("    var ei = 0u; var ej = 0u; var er = 0.0; var eg = 0.0; var emu = 0.0;{ent}"));
        self.line("    loop {");
        self.line("        if (refactor) {");
        self.refactor();
        self.line("        }");
        self.line(&format!("        if (pp == {m}u) {{"));
        self.scan();
        self.line(&format!("            if (pp == {m}u) {{ break; }}"));
        self.line("            emu = 0.0;");
        self.line("        }");
        self.line("        iterations = iterations + 1u;");
        self.line("        if (iterations > cap) { return false; }");
        self.iteration();
        self.line("    }");
        // The answer's multipliers, per pair.
        for p in 0..m {
            // (A slot not in use holds no pair: its index is M.)
            let terms: Vec<String> = (0..s).map(|k| format!("select(0.0, smu{k}, sid{k} == {p}u)")).collect();
            self.line(&format!("    gi_lam[{p}] = {};", sum(&terms)));
        }
        self.line("    return true;");
        self.line("}");
        self.out
    }

    /// The warm start: the last step's pairs with λ > 0, in pair order, the first nN of them,
    /// into the slots, by a network that moves each pair left by the count of pairs not taken
    /// before it, one bit of that count a stage (least significant first: no two pairs meet), so
    /// M·log₂M selects instead of one a pair and slot. A pair travels as its agents and index in
    /// one word (index | i << 16 | j << 24), its c and its r. Also sets the active pairs' bits.
    fn fill(&mut self) {
        let (s, m, d) = (self.s, self.pairs.len(), self.d);
        self.line("    let nt0 = 0u;");
        for p in 0..m {
            self.line(&format!("    let t{p} = qp_lambda[{p}] > 0.0 && gi_g2[{p}] > 0.0;"));
            self.line(&format!("    let nt{} = nt{p} + select(1u, 0u, t{p});", p + 1));
        }
        // Stage 0: every pair at its own place.
        for (p, &(i, j)) in self.pairs.clone().iter().enumerate() {
            let mut l = format!(
                "    let f0_{p}_v = t{p}; let f0_{p}_s = nt{p}; let f0_{p}_k = {}u; let f0_{p}_r = gi_r[{p}];",
                p | i << 16 | j << 24
            );
            for e in 0..d {
                write!(l, " let f0_{p}_c{e} = gi_c[{p}][{e}];").unwrap();
            }
            self.line(&l);
        }
        let mut stage = 0;
        let mut step = 1;
        while step < m {
            let (a, b) = (stage, stage + 1);
            for x in 0..m {
                let src = x + step;
                if src >= m {
                    let mut l = format!(
                        "    let f{b}_{x}_v = f{a}_{x}_v && (f{a}_{x}_s & {step}u) == 0u; let f{b}_{x}_s = f{a}_{x}_s; let f{b}_{x}_k = f{a}_{x}_k; let f{b}_{x}_r = f{a}_{x}_r;"
                    );
                    for e in 0..d {
                        write!(l, " let f{b}_{x}_c{e} = f{a}_{x}_c{e};").unwrap();
                    }
                    self.line(&l);
                    continue;
                }
                let mut l = format!(
                    "    let g{b}_{x} = f{a}_{src}_v && (f{a}_{src}_s & {step}u) != 0u; let f{b}_{x}_v = g{b}_{x} || (f{a}_{x}_v && (f{a}_{x}_s & {step}u) == 0u); let f{b}_{x}_s = select(f{a}_{x}_s, f{a}_{src}_s, g{b}_{x}); let f{b}_{x}_k = select(f{a}_{x}_k, f{a}_{src}_k, g{b}_{x}); let f{b}_{x}_r = select(f{a}_{x}_r, f{a}_{src}_r, g{b}_{x});"
                );
                for e in 0..d {
                    write!(l, " let f{b}_{x}_c{e} = select(f{a}_{x}_c{e}, f{a}_{src}_c{e}, g{b}_{x});").unwrap();
                }
                self.line(&l);
            }
            stage = b;
            step *= 2;
        }
        for k in 0..s.min(m) {
            let f = format!("f{stage}_{k}");
            let mut l = format!(
                "    sid{k} = select({m}u, {f}_k & 65535u, {f}_v); si{k} = ({f}_k >> 16u) & 255u; sj{k} = {f}_k >> 24u; sr{k} = {f}_r;"
            );
            for e in 0..d {
                write!(l, " sc{k}_{e} = {f}_c{e};").unwrap();
            }
            self.line(&l);
        }
        self.line(&format!("    var cnt = min({}u - nt{m}, {s}u);", m));
        for w in 0..m.div_ceil(32) {
            let bits: Vec<String> = (32 * w..m.min(32 * w + 32))
                .map(|p| format!("select(0u, {}u, t{p} && {p}u - nt{p} < {s}u)", 1u32 << (p % 32)))
                .collect();
            self.line(&format!("    var pa{w} = {};", bits.join(" | ")));
        }
    }

    /// Whether pair `p` is active (its bit).
    fn active(p: usize) -> String {
        format!("((pa{} >> {}u) & 1u) != 0u", p / 32, p % 32)
    }

    /// Sets (`on`) or clears the active bit of the run-time pair `id` where `when`.
    fn set_active(&mut self, id: &str, on: bool, when: &str, indent: &str) {
        let m = self.pairs.len();
        self.line(&format!("{indent}{{ let bit = 1u << ({id} & 31u); let word = {id} >> 5u;"));
        for w in 0..m.div_ceil(32) {
            let value = if on { format!("pa{w} | bit") } else { format!("pa{w} & ~bit") };
            self.line(&format!("{indent}  pa{w} = select(pa{w}, {value}, {when} && word == {w}u);"));
        }
        self.line(&format!("{indent}}}"));
    }

    /// The slots packed (the slots in use first, in order), R built again by Cholesky of their
    /// Gram matrix, and in the warm start its multipliers (N_WᵀN_W)⁻¹r_W with the most negative
    /// dropped while one is.
    fn refactor(&mut self) {
        let (s, d) = (self.s, self.d);
        self.line("            refactor = false;");
        self.line("            let pos0 = 0u;");
        for k in 1..s {
            self.line(&format!("            let pos{k} = pos{} + select(0u, 1u, gi_on(sid{}));", k - 1, k - 1));
        }
        // (Only where a slot was emptied: the warm start's fill leaves none.)
        self.line(&format!("            let used = pos{} + select(0u, 1u, gi_on(sid{}));", s - 1, s - 1));
        self.line("            if (used < cnt) {");
        self.line("            cnt = used;");
        for t in 0..s {
            for k in t + 1..s {
                let mut l = format!(
                    "            {{ let h = gi_on(sid{k}) && pos{k} == {t}u; sid{t} = select(sid{t}, sid{k}, h); si{t} = select(si{t}, si{k}, h); sj{t} = select(sj{t}, sj{k}, h); sr{t} = select(sr{t}, sr{k}, h); smu{t} = select(smu{t}, smu{k}, h);"
                );
                for e in 0..d {
                    write!(l, " sc{t}_{e} = select(sc{t}_{e}, sc{k}_{e}, h);").unwrap();
                }
                l.push_str(" }");
                self.line(&l);
            }
            self.line(&format!("            sid{t} = select({}u, sid{t}, {t}u < cnt);", self.pairs.len()));
        }
        self.line("            }");
        // Cholesky, column by column; a column whose part outside the span of the earlier ones
        // is below QP_DUAL_DEPENDENT of its length leaves the set (only the warm start may lose
        // one: the method keeps its active normals independent).
        self.line("            var lost = false;");
        for k in 0..s {
            for l in 0..k {
                let g =
                    format!("gi_sign(si{l}, sj{l}, si{k}, sj{k}) * ({})", self.dot_slot(l, |e| format!("sc{k}_{e}")));
                let terms: Vec<String> = (0..l).map(|x| format!("r{x}_{l} * r{x}_{k}")).collect();
                self.line(&format!(
                    "            r{l}_{k} = select(0.0, ({}) * iv{l}, gi_on(sid{l}) && gi_on(sid{k}));",
                    minus(&g, &terms)
                ));
            }
            let terms: Vec<String> = (0..k).map(|x| format!("r{x}_{k} * r{x}_{k}")).collect();
            self.line(&format!(
                "            {{ let g = 2.0 * ({}); let dd = {}; let ok = gi_on(sid{k}) && dd > QP_DUAL_DEPENDENT * QP_DUAL_DEPENDENT * g; let out = gi_on(sid{k}) && !ok; lost = lost || out;",
                self.dot_slot(k, |e| format!("sc{k}_{e}")),
                minus("g", &terms)
            ));
            self.set_active(&format!("sid{k}"), false, "out", "              ");
            self.line(&format!("              sid{k} = select(sid{k}, {}u, out);", self.pairs.len()));
            for l in 0..k {
                self.line(&format!("              r{l}_{k} = select(0.0, r{l}_{k}, ok);"));
            }
            self.line(&format!("              r{k}_{k} = select(1.0, sqrt(dd), ok); iv{k} = 1.0 / r{k}_{k}; }}"));
        }
        self.line("            if (lost && !warm) { return false; }");
        self.line("            if (warm) {");
        for k in 0..s {
            self.line(&format!("                w{k} = select(0.0, sr{k}, gi_on(sid{k}));"));
        }
        self.solve("w");
        self.line(&format!("                var worst = {s}u;"));
        self.line("                var least = 0.0;");
        for k in 0..s {
            self.line(&format!(
                "                {{ let h = gi_on(sid{k}) && w{k} < least; least = select(least, w{k}, h); worst = select(worst, {k}u, h); }}"
            ));
        }
        self.line(&format!("                if (worst < {s}u) {{"));
        self.line("                    drops = drops + 1u;");
        self.line("                    if (drops > QP_DUAL_DROP_ROUNDS) { return false; }");
        self.drop_slot("worst", "                    ");
        self.line("                    refactor = true;");
        self.line("                    continue;");
        self.line("                }");
        for k in 0..s {
            self.line(&format!("                smu{k} = w{k};"));
        }
        self.line("                {");
        self.incidences("                ");
        self.agent_sum("v", "=", "smu", "                ");
        self.line("                }");
        self.line("                warm = false;");
        self.line("            }");
    }

    /// Clears the slot at run-time position `which` (its multiplier is 0).
    fn drop_slot(&mut self, which: &str, indent: &str) {
        let (s, m) = (self.s, self.pairs.len());
        let id: Vec<String> = (0..s).map(|k| format!("select(0u, sid{k}, {which} == {k}u)")).collect();
        self.line(&format!("{indent}let gone = {};", id.join(" + ")));
        for k in 0..s {
            self.line(&format!("{indent}sid{k} = select(sid{k}, {m}u, {which} == {k}u);"));
        }
        self.set_active("gone", false, &format!("gone < {m}u"), indent);
    }

    /// x ← (RᵀR)⁻¹x over the slots (x given by its name's prefix; 0 where a slot is not in use).
    fn solve(&mut self, x: &str) {
        let s = self.s;
        for k in 0..s {
            let terms: Vec<String> = (0..k).map(|l| format!("r{l}_{k} * {x}{l}")).collect();
            self.line(&format!(
                "                {x}{k} = select(0.0, ({}) * iv{k}, gi_on(sid{k}));",
                minus(&format!("{x}{k}"), &terms)
            ));
        }
        for k in (0..s).rev() {
            let terms: Vec<String> = (k + 1..s).map(|l| format!("r{k}_{l} * {x}{l}")).collect();
            self.line(&format!("                {x}{k} = ({}) * iv{k};", minus(&format!("{x}{k}"), &terms)));
        }
    }

    /// n{a}_{k}: +1 where slot k's constraint has agent a as its i, −1 as its j, else 0 (g_k at
    /// agent a is n_ak·c_k), for the sums below, in the block where it is called.
    fn incidences(&mut self, indent: &str) {
        for a in 0..self.n {
            let l: String = (0..self.s)
                .map(|k| format!(" let n{a}_{k} = select(0.0, 1.0, si{k} == {a}u) - select(0.0, 1.0, sj{k} == {a}u);"))
                .collect();
            self.line(&format!("{indent}{}", l.trim_start()));
        }
    }

    /// `target` (v or z, per agent) `op` Σ_k coef_k g_k, with the incidences in scope.
    fn agent_sum(&mut self, target: &str, op: &str, coef: &str, indent: &str) {
        let (s, n, d) = (self.s, self.n, self.d);
        for a in 0..n {
            for e in 0..d {
                let terms: Vec<String> = (0..s).map(|k| format!("n{a}_{k} * ({coef}{k} * sc{k}_{e})")).collect();
                let rhs = terms.join(" + ");
                match op {
                    "=" => self.line(&format!("{indent}{target}{a}_{e} = {rhs};")),
                    _ => self.line(&format!("{indent}{target}{a}_{e} = {target}{a}_{e} - ({rhs});")),
                }
            }
        }
    }

    /// The most violated constraint (by distance to its half-space) not active, into pp and
    /// its terms e*.
    fn scan(&mut self) {
        let d = self.d;
        self.line("            var best = 0.0;");
        for (p, &(i, j)) in self.pairs.clone().iter().enumerate() {
            let s = (0..d).map(|e| format!("gi_c[{p}][{e}] * (v{i}_{e} - v{j}_{e})")).collect::<Vec<_>>().join(" + ");
            let mut l = format!(
                "            {{ let s = {s} - gi_r[{p}]; let dist = s * inverseSqrt(max(gi_g2[{p}], 1e-30)); let b = !({act}) && gi_g2[{p}] > 0.0 && s < -QP_DUAL_VIOLATED * (*tol)[{p}] && (pp == {m}u || dist < best); pp = select(pp, {p}u, b); best = select(best, dist, b); ei = select(ei, {i}u, b); ej = select(ej, {j}u, b); er = select(er, gi_r[{p}], b); eg = select(eg, gi_g2[{p}], b);",
                m = self.pairs.len(),
                act = Self::active(p)
            );
            for e in 0..d {
                write!(l, " ec{e} = select(ec{e}, gi_c[{p}][{e}], b);").unwrap();
            }
            l.push_str(" }");
            self.line(&l);
        }
    }

    /// v[x] component e for a run-time agent `x`.
    fn at_agent(&self, field: &str, x: &str, e: usize) -> String {
        (0..self.n).map(|a| format!("select(0.0, {field}{a}_{e}, {x} == {a}u)")).collect::<Vec<_>>().join(" + ")
    }

    /// One iteration: the directions (z = g_p − N_A st, st = (N_AᵀN_A)⁻¹N_Aᵀg_p, by two passes of
    /// Gram–Schmidt; y = R·st), the step, and the addition of p or the drop that limits it.
    fn iteration(&mut self) {
        let (s, n, d, m) = (self.s, self.n, self.d, self.pairs.len());
        let ind = "        ";
        self.incidences(ind);
        for k in 0..s {
            self.line(&format!(
                "{ind}st{k} = select(0.0, gi_sign(si{k}, sj{k}, ei, ej) * ({}), gi_on(sid{k}));",
                self.dot_slot(k, |e| format!("ec{e}"))
            ));
        }
        self.solve("st");
        for a in 0..n {
            for e in 0..d {
                self.line(&format!("{ind}z{a}_{e} = select(0.0, ec{e}, ei == {a}u) - select(0.0, ec{e}, ej == {a}u);"));
            }
        }
        self.agent_sum("z", "-=", "st", ind);
        // The second pass: what of z the first left inside the span.
        for k in 0..s {
            let terms: Vec<String> = (0..d)
                .map(|e| {
                    format!(
                        "sc{k}_{e} * ({})",
                        (0..n).map(|a| format!("n{a}_{k} * z{a}_{e}")).collect::<Vec<_>>().join(" + ")
                    )
                })
                .collect();
            self.line(&format!("{ind}w{k} = select(0.0, {}, gi_on(sid{k}));", terms.join(" + ")));
        }
        self.solve("w");
        self.agent_sum("z", "-=", "w", ind);
        for k in 0..s {
            self.line(&format!("{ind}st{k} = st{k} + w{k};"));
        }
        for k in 0..s {
            let terms: Vec<String> = (k..s).map(|l| format!("r{k}_{l} * st{l}")).collect();
            self.line(&format!("{ind}y{k} = {};", sum(&terms)));
        }
        let zz: Vec<String> = (0..n).flat_map(|a| (0..d).map(move |e| format!("z{a}_{e} * z{a}_{e}"))).collect();
        self.line(&format!("{ind}let zg = {};", sum(&zz)));
        self.line(&format!("{ind}let dependent = zg <= QP_DUAL_DEPENDENT * QP_DUAL_DEPENDENT * eg;"));
        // The largest dual step keeping every active multiplier ≥ 0, and who limits it.
        self.line(&format!("{ind}var t1 = BIG;"));
        self.line(&format!("{ind}var limit = {s}u;"));
        for k in 0..s {
            self.line(&format!(
                "{ind}{{ let h = gi_on(sid{k}) && st{k} > 0.0 && smu{k} / st{k} < t1; t1 = select(t1, smu{k} / st{k}, h); limit = select(limit, {k}u, h); }}"
            ));
        }
        let slack: Vec<String> = (0..d)
            .map(|e| format!("ec{e} * (({}) - ({}))", self.at_agent("v", "ei", e), self.at_agent("v", "ej", e)))
            .collect();
        self.line(&format!("{ind}let slack = {} - er;", slack.join(" + ")));
        self.line(&format!("{ind}let t2 = select(max(-slack / zg, 0.0), BIG, dependent);"));
        self.line(&format!("{ind}let t = min(t1, t2);"));
        self.line(&format!("{ind}if (!(t < BIG)) {{ return false; }}"));
        self.line(&format!("{ind}if (!dependent) {{"));
        for a in 0..n {
            for e in 0..d {
                self.line(&format!("{ind}    v{a}_{e} = v{a}_{e} + t * z{a}_{e};"));
            }
        }
        self.line(&format!("{ind}}}"));
        for k in 0..s {
            self.line(&format!("{ind}smu{k} = select(smu{k}, max(smu{k} - t * st{k}, 0.0), gi_on(sid{k}));"));
        }
        self.line(&format!("{ind}emu = emu + t;"));
        self.line(&format!("{ind}if (t2 <= t1) {{"));
        self.line(&format!("{ind}    if (cnt >= {s}u) {{ return false; }}"));
        self.line(&format!("{ind}    let zn = sqrt(zg);"));
        for k in 0..s {
            let mut l = format!(
                "{ind}    {{ let h = cnt == {k}u; sid{k} = select(sid{k}, pp, h); si{k} = select(si{k}, ei, h); sj{k} = select(sj{k}, ej, h); sr{k} = select(sr{k}, er, h); smu{k} = select(smu{k}, emu, h); r{k}_{k} = select(r{k}_{k}, zn, h); iv{k} = select(iv{k}, 1.0 / zn, h);"
            );
            for e in 0..d {
                write!(l, " sc{k}_{e} = select(sc{k}_{e}, ec{e}, h);").unwrap();
            }
            for x in 0..k {
                write!(l, " r{x}_{k} = select(r{x}_{k}, y{x}, h);").unwrap();
            }
            l.push_str(" }");
            self.line(&l);
        }
        self.line(&format!("{ind}    cnt = cnt + 1u;"));
        self.set_active("pp", true, "true", &format!("{ind}    "));
        self.line(&format!("{ind}    pp = {m}u;"));
        self.line(&format!("{ind}}} else {{"));
        self.drop_slot("limit", &format!("{ind}    "));
        self.line(&format!("{ind}    refactor = true;"));
        self.line(&format!("{ind}}}"));
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::prelude::*;
    use rand::rngs::StdRng;

    /// The fill's network (`Writer::fill`), stage by stage as written out: a pair moves left by
    /// `step` when that bit of its count of pairs not taken before it is set. For random takes of
    /// every density and M up to 496: no two pairs ever meet, and the first nN slots end holding
    /// the taken pairs in pair order.
    #[test]
    fn the_fill_network_packs_the_taken_pairs_in_order() {
        let mut rng = StdRng::seed_from_u64(7);
        for m in [6, 28, 66, 120, 465, 496] {
            for density in [0.0, 0.05, 0.3, 0.7, 1.0] {
                let take: Vec<bool> = (0..m).map(|_| rng.random_bool(density)).collect();
                // (valid, shift, pair) per place, as the stage lets hold them.
                let mut at: Vec<(bool, usize, usize)> = Vec::with_capacity(m);
                let mut skipped = 0;
                for (p, &t) in take.iter().enumerate() {
                    at.push((t, skipped, p));
                    skipped += usize::from(!t);
                }
                let mut step = 1;
                while step < m {
                    let old = at.clone();
                    for x in 0..m {
                        let stay = old[x].0 && old[x].1 & step == 0;
                        let come = x + step < m && old[x + step].0 && old[x + step].1 & step != 0;
                        assert!(!(stay && come), "M = {m}: two pairs meet at {x}, step {step}");
                        at[x] = if come { old[x + step] } else { (stay, old[x].1, old[x].2) };
                    }
                    step *= 2;
                }
                let taken: Vec<usize> = (0..m).filter(|&p| take[p]).collect();
                let packed: Vec<usize> = at.iter().take_while(|a| a.0).map(|a| a.2).collect();
                assert_eq!(packed, taken, "M = {m}, density {density}");
                assert!(at[taken.len()..].iter().all(|a| !a.0));
            }
        }
    }

    /// Written out only where it fits, and with none of the arrays the driver would have to keep
    /// in memory: every name of the method is a value of its own. Beyond, the array form, sized
    /// for nN.
    #[test]
    fn the_method_is_written_out_where_it_fits() {
        assert!(written_out(16, 2) && written_out(10, 3) && !written_out(17, 2) && !written_out(11, 3));
        let arrays = qp_dual_source(17, 2);
        assert!(
            arrays.contains("const QP_NV: u32 = 34u;") && arrays.contains("var<private> gi_rr: array<f32, QP_RR>;")
        );
        let src = qp_dual_source(8, 2);
        assert!(!src.lines().any(|l| l.contains("var ") && l.contains("array<")));
        assert!(!src.contains("for (") && src.matches("loop {").count() == 1);
        // 16 slots, the last of R's columns and the last pair's terms.
        assert!(src.contains("var r15_15 = 1.0;") && src.contains("gi_lam[27] ="));
    }
}
