//! A 2-D pose graph and its sparse, robust least-squares optimiser.
//!
//! Nodes are sensor poses in the map frame; an edge is a measurement of the pose of its `to` node
//! seen from its `from` node, with an information matrix (inverse covariance) in the `from` frame.
//! The error of an edge is the standard SE(2) one (Grisetti et al. 2010, "A tutorial on graph-based
//! SLAM"):
//!
//! ```text
//! e = ( R_zᵀ (R_iᵀ (t_j − t_i) − t_z),  wrap(θ_j − θ_i − θ_z) )
//! ```
//!
//! and the optimiser minimises `Σ ρ(eᵀ Ω e)` with Levenberg–Marquardt, `ρ` the edge's kernel:
//! quadratic for the edges of the incremental matcher and the odometry, and a robust one (Cauchy by
//! default) for loop closures, so that one wrong closure pulls with a bounded force instead of
//! bending the map (iteratively reweighted: each step uses the weight `ρ'(χ²)` of the current
//! error). The first node is held fixed (it defines the map frame).
//!
//! The normal equations are solved by a sparse block Cholesky factorisation (3×3 blocks, one per
//! node) in a minimum-degree elimination order: the graph of a run is a chain with a few long edges,
//! whose factor stays almost as sparse as the chain itself. No dependency is needed for that.

use crate::mapping::geometry::{Pose2, normalize_angle};

/// A 3×3 matrix, row-major.
pub type Mat3 = [[f64; 3]; 3];

const ZERO3: Mat3 = [[0.0; 3]; 3];

/// What an edge stands for (kept for statistics, drawing and the consistency checks).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum EdgeKind {
    /// Consecutive nodes, from the incremental scan matcher.
    Matched,
    /// Consecutive nodes, from the odometry alone (the match was refused or impossible).
    Odometry,
    /// A verified loop closure between a node and an older part of the map.
    Loop,
    /// The end-of-run alignment of two nearby nodes' scans (point-to-line ICP).
    Aligned,
}

/// How an edge's squared error `s = eᵀ Ω e` enters the cost.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Kernel {
    /// `s`.
    Quadratic,
    /// Huber: `s` up to `δ²`, then `2δ√s − δ²` (δ in units of √χ²).
    Huber(f64),
    /// Cauchy: `δ² ln(1 + s/δ²)`; the pull of an error far beyond δ fades.
    Cauchy(f64),
}

impl Kernel {
    /// `ρ(s)`.
    pub fn cost(self, s: f64) -> f64 {
        match self {
            Kernel::Quadratic => s,
            Kernel::Huber(d) => {
                let r = s.max(0.0).sqrt();
                if r <= d { s } else { 2.0 * d * r - d * d }
            }
            Kernel::Cauchy(d) => d * d * (s / (d * d)).ln_1p(),
        }
    }

    /// `ρ'(s)`: the weight of the edge's information in the next step.
    pub fn weight(self, s: f64) -> f64 {
        match self {
            Kernel::Quadratic => 1.0,
            Kernel::Huber(d) => {
                let r = s.max(0.0).sqrt();
                if r <= d { 1.0 } else { d / r }
            }
            Kernel::Cauchy(d) => 1.0 / (1.0 + s / (d * d)),
        }
    }
}

/// One measurement between two nodes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Edge {
    /// The node the measurement is taken from.
    pub from: usize,
    /// The node measured.
    pub to: usize,
    /// Pose of `to` in the frame of `from`.
    pub measurement: Pose2,
    /// Inverse covariance of the measurement, in the frame of `from`: (x, y, θ).
    pub information: Mat3,
    /// How its error is weighed.
    pub kernel: Kernel,
    /// What it stands for.
    pub kind: EdgeKind,
}

impl Edge {
    /// An edge with a diagonal information: standard deviations `sigma_m` (both axes) and
    /// `sigma_rad`.
    pub fn diagonal(
        from: usize,
        to: usize,
        measurement: Pose2,
        sigma_m: f64,
        sigma_rad: f64,
        kernel: Kernel,
        kind: EdgeKind,
    ) -> Self {
        let it = 1.0 / (sigma_m * sigma_m).max(1e-12);
        let ir = 1.0 / (sigma_rad * sigma_rad).max(1e-12);
        Self {
            from,
            to,
            measurement,
            information: [[it, 0.0, 0.0], [0.0, it, 0.0], [0.0, 0.0, ir]],
            kernel,
            kind,
        }
    }

    /// The error vector of this edge for node poses `xi` (from) and `xj` (to).
    pub fn error(&self, xi: &Pose2, xj: &Pose2) -> [f64; 3] {
        let z = &self.measurement;
        let (si, ci) = xi.theta.sin_cos();
        let (sz, cz) = z.theta.sin_cos();
        let (dx, dy) = (xj.x - xi.x, xj.y - xi.y);
        // R_iᵀ Δt − t_z, then R_zᵀ of it.
        let (lx, ly) = (ci * dx + si * dy - z.x, -si * dx + ci * dy - z.y);
        [
            cz * lx + sz * ly,
            -sz * lx + cz * ly,
            normalize_angle(xj.theta - xi.theta - z.theta),
        ]
    }

    /// `eᵀ Ω e` at the given node poses.
    pub fn chi2(&self, xi: &Pose2, xj: &Pose2) -> f64 {
        let e = self.error(xi, xj);
        quad(&self.information, &e)
    }
}

/// Settings of one optimisation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OptimizeConfig {
    /// Largest number of Levenberg–Marquardt steps.
    pub max_iterations: u32,
    /// Stop when a step lowers the cost by less than this fraction.
    pub relative_tolerance: f64,
}

impl Default for OptimizeConfig {
    fn default() -> Self {
        Self {
            max_iterations: 30,
            relative_tolerance: 1e-6,
        }
    }
}

/// What one optimisation did.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct OptimizeReport {
    /// Steps tried (accepted or not).
    pub iterations: u32,
    /// Robust cost before.
    pub initial_cost: f64,
    /// Robust cost after.
    pub final_cost: f64,
    /// False when the factorisation failed at every damping tried (the poses are then unchanged).
    pub solved: bool,
}

/// Nodes and edges.
#[derive(Clone, Debug, Default)]
pub struct PoseGraph {
    poses: Vec<Pose2>,
    edges: Vec<Edge>,
}

impl PoseGraph {
    /// An empty graph.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds a node; returns its index. Node 0 is held fixed by the optimiser.
    pub fn add_node(&mut self, pose: Pose2) -> usize {
        self.poses.push(pose);
        self.poses.len() - 1
    }

    /// Adds an edge between existing nodes (ignored, returning false, when an index is out of range,
    /// the edge is a loop on one node, or a number is not finite).
    pub fn add_edge(&mut self, edge: Edge) -> bool {
        let finite = edge.measurement.is_finite()
            && edge.information.iter().flatten().all(|v| v.is_finite());
        if edge.from == edge.to
            || edge.from >= self.poses.len()
            || edge.to >= self.poses.len()
            || !finite
        {
            return false;
        }
        self.edges.push(edge);
        true
    }

    /// Removes every edge for which `keep` is false.
    pub fn retain_edges(&mut self, keep: impl FnMut(&Edge) -> bool) {
        self.edges.retain(keep);
    }

    /// Node poses.
    pub fn poses(&self) -> &[Pose2] {
        &self.poses
    }

    /// One node's pose.
    pub fn pose(&self, node: usize) -> Option<Pose2> {
        self.poses.get(node).copied()
    }

    /// Sets one node's pose (e.g. the initial guess of a new node).
    pub fn set_pose(&mut self, node: usize, pose: Pose2) {
        if let Some(p) = self.poses.get_mut(node) {
            *p = pose;
        }
    }

    /// The edges.
    pub fn edges(&self) -> &[Edge] {
        &self.edges
    }

    /// Number of nodes.
    pub fn len(&self) -> usize {
        self.poses.len()
    }

    /// True without nodes.
    pub fn is_empty(&self) -> bool {
        self.poses.is_empty()
    }

    /// `eᵀ Ω e` of one edge at the current poses.
    pub fn edge_chi2(&self, edge: &Edge) -> f64 {
        match (self.poses.get(edge.from), self.poses.get(edge.to)) {
            (Some(a), Some(b)) => edge.chi2(a, b),
            _ => 0.0,
        }
    }

    /// The robust cost of every edge at the current poses.
    pub fn cost(&self) -> f64 {
        self.cost_at(&self.poses)
    }

    fn cost_at(&self, poses: &[Pose2]) -> f64 {
        self.edges
            .iter()
            .filter_map(|e| {
                let (a, b) = (poses.get(e.from)?, poses.get(e.to)?);
                Some(e.kernel.cost(e.chi2(a, b)))
            })
            .sum()
    }

    /// Levenberg–Marquardt on every node but the first. The poses are updated in place.
    pub fn optimize(&mut self, config: &OptimizeConfig) -> OptimizeReport {
        let n = self.poses.len();
        let initial = self.cost();
        let mut report = OptimizeReport {
            iterations: 0,
            initial_cost: initial,
            final_cost: initial,
            solved: true,
        };
        if n < 2 || self.edges.is_empty() {
            return report;
        }
        let symbolic = self.symbolic();
        let mut cost = initial;
        let mut lambda = 1e-5;
        let mut solved_once = false;
        for _ in 0..config.max_iterations {
            report.iterations += 1;
            let (diag, off, rhs) = self.normal_equations(&symbolic);
            let max_diag = diag
                .iter()
                .flat_map(|d| (0..3).map(move |k| d[k][k]))
                .fold(0.0f64, f64::max);
            if !(max_diag.is_finite() && max_diag > 0.0) {
                break;
            }
            // Damping grows until the step lowers the cost (or gives up).
            let mut improved = false;
            while lambda < 1e8 {
                let mut damped = diag.clone();
                for (d, orig) in damped.iter_mut().zip(&diag) {
                    for k in 0..3 {
                        d[k][k] += lambda * (orig[k][k] + 1e-9 * max_diag);
                    }
                }
                let Some(step) = symbolic.solve(&damped, &off, &rhs) else {
                    lambda *= 10.0;
                    continue;
                };
                solved_once = true;
                let mut candidate = self.poses.clone();
                for (node, p) in candidate.iter_mut().enumerate().skip(1) {
                    let Some(d) = step.get(node - 1) else {
                        continue;
                    };
                    p.x -= d[0];
                    p.y -= d[1];
                    p.theta = normalize_angle(p.theta - d[2]);
                }
                let c = self.cost_at(&candidate);
                if c.is_finite() && c <= cost {
                    let gain = (cost - c) / cost.max(1e-300);
                    self.poses = candidate;
                    cost = c;
                    lambda = (lambda * 0.2).max(1e-9);
                    improved = gain > config.relative_tolerance;
                    break;
                }
                lambda *= 10.0;
            }
            if !improved {
                break;
            }
        }
        report.final_cost = cost;
        report.solved = solved_once;
        report
    }

    /// The elimination order and factor structure of the current edges (node 0 is fixed: variable
    /// `v` is node `v + 1`).
    fn symbolic(&self) -> Symbolic {
        let m = self.poses.len().saturating_sub(1);
        let var = |node: usize| node.checked_sub(1);
        let mut adjacency: Vec<Vec<usize>> = vec![Vec::new(); m];
        for e in &self.edges {
            if let (Some(a), Some(b)) = (var(e.from), var(e.to)) {
                if let Some(l) = adjacency.get_mut(a) {
                    l.push(b);
                }
                if let Some(l) = adjacency.get_mut(b) {
                    l.push(a);
                }
            }
        }
        Symbolic::minimum_degree(&adjacency)
    }

    /// The covariance of every node's pose (x, y, θ in the map frame) relative to node 0, which
    /// defines the map frame and has none: the diagonal blocks of the inverse of the Gauss–Newton
    /// system at the current poses, robust weights included. That is how far the graph itself
    /// believes each pose may be off, given its edges' stated errors.
    ///
    /// Computed from the sparse factor by the Takahashi recursion (Takahashi, Fagan and Chen 1973):
    /// only the blocks in the factor's pattern are formed, so it costs about one factorisation.
    /// `None` when the system is singular (a node no edge ties down).
    pub fn marginal_covariances(&self) -> Option<Vec<Mat3>> {
        let n = self.poses.len();
        if n == 0 {
            return None;
        }
        let mut out = vec![ZERO3; n];
        if n == 1 {
            return Some(out);
        }
        let sym = self.symbolic();
        let (diag, off, _) = self.normal_equations(&sym);
        let (lkk, l) = sym.factor(&diag, &off)?;
        let m = sym.order.len();
        // Σ = H⁻¹ with H = L̃ D L̃ᵀ (L̃_rk = L_rk L_kk⁻¹, D_k = L_kk L_kkᵀ), column by column from
        // the last: Σ_rk = −Σ_{s∈S(k)} Σ_rs L̃_sk and Σ_kk = D_k⁻¹ − Σ_{r∈S(k)} L̃_rkᵀ Σ_rk.
        let mut sig_diag = vec![ZERO3; m];
        let mut sig_off: Vec<Vec<Mat3>> = sym.cols.iter().map(|c| vec![ZERO3; c.len()]).collect();
        for k in (0..m).rev() {
            let inv_l = lower_inverse(lkk.get(k)?);
            let rows = sym.cols.get(k)?;
            let unit: Vec<Mat3> = l.get(k)?.iter().map(|b| mul(b, &inv_l)).collect();
            // Σ_rs for two later positions r, s of column k (both already known).
            let block = |r: usize, s: usize, sd: &[Mat3], so: &[Vec<Mat3>]| -> Option<Mat3> {
                match r.cmp(&s) {
                    std::cmp::Ordering::Equal => sd.get(r).copied(),
                    std::cmp::Ordering::Greater => so.get(s)?.get(sym.find(s, r)?).copied(),
                    std::cmp::Ordering::Less => Some(transpose(so.get(r)?.get(sym.find(r, s)?)?)),
                }
            };
            let mut column = vec![ZERO3; rows.len()];
            for (i, &r) in rows.iter().enumerate() {
                let mut acc = ZERO3;
                for (j, &s2) in rows.iter().enumerate() {
                    let srs = block(r, s2, &sig_diag, &sig_off)?;
                    add_to(&mut acc, &mul(&srs, unit.get(j)?));
                }
                *column.get_mut(i)? = scale3(&acc, -1.0);
            }
            let mut skk = mul_t(&inv_l, &inv_l);
            for (u, srk) in unit.iter().zip(&column) {
                sub_from(&mut skk, &mul_t(u, srk));
            }
            *sig_diag.get_mut(k)? = skk;
            *sig_off.get_mut(k)? = column;
        }
        for (k, &v) in sym.order.iter().enumerate() {
            *out.get_mut(v + 1)? = *sig_diag.get(k)?;
        }
        out.iter()
            .flatten()
            .flatten()
            .all(|v| v.is_finite())
            .then_some(out)
    }

    /// The Gauss–Newton system at the current poses (robust weights included), in the symbolic
    /// factor's layout: diagonal blocks and lower off-diagonal blocks per column, and the gradient.
    fn normal_equations(&self, sym: &Symbolic) -> (Vec<Mat3>, Vec<Vec<Mat3>>, Vec<[f64; 3]>) {
        let m = sym.order.len();
        let mut diag = vec![ZERO3; m];
        let mut off: Vec<Vec<Mat3>> = sym.cols.iter().map(|c| vec![ZERO3; c.len()]).collect();
        let mut rhs = vec![[0.0; 3]; m];
        for e in &self.edges {
            let (Some(xi), Some(xj)) = (self.poses.get(e.from), self.poses.get(e.to)) else {
                continue;
            };
            let err = e.error(xi, xj);
            let w = e.kernel.weight(quad(&e.information, &err));
            let omega = scale3(&e.information, w);
            let (a, b) = jacobians(e, xi, xj);
            // Variables (None for the fixed first node), as positions in the elimination order.
            let pi = e.from.checked_sub(1).and_then(|v| sym.pos.get(v).copied());
            let pj = e.to.checked_sub(1).and_then(|v| sym.pos.get(v).copied());
            let at_omega = mul_t(&a, &omega);
            let bt_omega = mul_t(&b, &omega);
            if let Some(p) = pi {
                add_to(&mut diag[p], &mul(&at_omega, &a));
                add_vec(&mut rhs[p], &mul_vec(&at_omega, &err));
            }
            if let Some(q) = pj {
                add_to(&mut diag[q], &mul(&bt_omega, &b));
                add_vec(&mut rhs[q], &mul_vec(&bt_omega, &err));
            }
            if let (Some(p), Some(q)) = (pi, pj) {
                // H_ij = Aᵀ Ω B sits at (row p, column q); store the lower one.
                let hij = mul(&at_omega, &b);
                let (row, col, block) = if p > q {
                    (p, q, hij)
                } else {
                    (q, p, transpose(&hij))
                };
                if let Some(k) = sym.find(col, row) {
                    add_to(&mut off[col][k], &block);
                }
            }
        }
        (diag, off, rhs)
    }
}

/// `∂e/∂x_i` and `∂e/∂x_j` of an edge.
fn jacobians(e: &Edge, xi: &Pose2, xj: &Pose2) -> (Mat3, Mat3) {
    let (si, ci) = xi.theta.sin_cos();
    let (sz, cz) = e.measurement.theta.sin_cos();
    let (dx, dy) = (xj.x - xi.x, xj.y - xi.y);
    // M = R_zᵀ R_iᵀ.
    let m = [
        [cz * ci - sz * si, cz * si + sz * ci],
        [-sz * ci - cz * si, -sz * si + cz * ci],
    ];
    // d(R_iᵀ Δt)/dθ_i, then R_zᵀ of it.
    let (gx, gy) = (-si * dx + ci * dy, -ci * dx - si * dy);
    let (hx, hy) = (cz * gx + sz * gy, -sz * gx + cz * gy);
    let a = [
        [-m[0][0], -m[0][1], hx],
        [-m[1][0], -m[1][1], hy],
        [0.0, 0.0, -1.0],
    ];
    let b = [
        [m[0][0], m[0][1], 0.0],
        [m[1][0], m[1][1], 0.0],
        [0.0, 0.0, 1.0],
    ];
    (a, b)
}

/// The elimination order and the structure of the Cholesky factor.
#[derive(Clone, Debug)]
struct Symbolic {
    /// Variable eliminated at each position.
    order: Vec<usize>,
    /// Position of each variable.
    pos: Vec<usize>,
    /// For each position, the positions (ascending, all later) of the factor's non-zero blocks in
    /// its column.
    cols: Vec<Vec<usize>>,
}

impl Symbolic {
    /// Minimum-degree order by explicit elimination (exact degrees; the graphs here have a few
    /// thousand nodes of degree 2–10).
    fn minimum_degree(adjacency: &[Vec<usize>]) -> Self {
        use std::cmp::Reverse;
        use std::collections::{BTreeSet, BinaryHeap};
        let m = adjacency.len();
        let mut adj: Vec<BTreeSet<usize>> = adjacency
            .iter()
            .enumerate()
            .map(|(v, l)| l.iter().copied().filter(|&u| u != v && u < m).collect())
            .collect();
        let mut eliminated = vec![false; m];
        let mut heap: BinaryHeap<Reverse<(usize, usize)>> = adj
            .iter()
            .enumerate()
            .map(|(v, s)| Reverse((s.len(), v)))
            .collect();
        let mut order = Vec::with_capacity(m);
        let mut neighbours_at: Vec<Vec<usize>> = vec![Vec::new(); m];
        while let Some(Reverse((degree, v))) = heap.pop() {
            if eliminated.get(v).copied().unwrap_or(true) || adj[v].len() != degree {
                continue;
            }
            eliminated[v] = true;
            order.push(v);
            let nbrs: Vec<usize> = std::mem::take(&mut adj[v]).into_iter().collect();
            for &u in &nbrs {
                adj[u].remove(&v);
                for &w in &nbrs {
                    if w != u {
                        adj[u].insert(w);
                    }
                }
            }
            for &u in &nbrs {
                heap.push(Reverse((adj[u].len(), u)));
            }
            neighbours_at[v] = nbrs;
        }
        let mut pos = vec![0; m];
        for (k, &v) in order.iter().enumerate() {
            pos[v] = k;
        }
        let cols = order
            .iter()
            .map(|&v| {
                let mut c: Vec<usize> = neighbours_at[v].iter().map(|&u| pos[u]).collect();
                c.sort_unstable();
                c
            })
            .collect();
        Self { order, pos, cols }
    }

    /// Index of row position `row` within column position `col`.
    fn find(&self, col: usize, row: usize) -> Option<usize> {
        self.cols.get(col)?.binary_search(&row).ok()
    }

    /// The block Cholesky factor `H = L Lᵀ` of `H` given as in [`Symbolic::solve`]: the diagonal
    /// blocks `L_kk` and the lower blocks per column. `None` when `H` is not positive definite.
    fn factor(&self, diag: &[Mat3], off: &[Vec<Mat3>]) -> Option<(Vec<Mat3>, Vec<Vec<Mat3>>)> {
        let m = self.order.len();
        let mut d = diag.to_vec();
        let mut l: Vec<Vec<Mat3>> = off.to_vec();
        let mut lkk = vec![ZERO3; m];
        for k in 0..m {
            let c = chol3(d.get(k)?)?;
            *lkk.get_mut(k)? = c;
            let (done, rest) = l.split_at_mut(k + 1);
            let col = done.get_mut(k)?;
            for b in col.iter_mut() {
                // L_rk = A_rk · L_kk⁻ᵀ: solve L_kk Xᵀ = A_rkᵀ row by row.
                *b = right_solve_lt(&c, b);
            }
            let rows = self.cols.get(k)?;
            for (i, &ri) in rows.iter().enumerate() {
                let li = col.get(i)?;
                for (j, &rj) in rows.iter().enumerate().take(i + 1) {
                    let lj = col.get(j)?;
                    let prod = mul_bt(li, lj);
                    if i == j {
                        sub_from(d.get_mut(ri)?, &prod);
                    } else {
                        // Block (ri, rj) with ri > rj lives in column rj.
                        let idx = self.find(rj, ri)?;
                        let target = rest.get_mut(rj - k - 1)?.get_mut(idx)?;
                        sub_from(target, &prod);
                    }
                }
            }
        }
        Some((lkk, l))
    }

    /// Solves `H x = g` where `H` is given by its diagonal blocks and lower blocks (in this
    /// structure's positions) and `g` per position; returns `x` per variable. `None` when `H` is
    /// not positive definite.
    fn solve(&self, diag: &[Mat3], off: &[Vec<Mat3>], g: &[[f64; 3]]) -> Option<Vec<[f64; 3]>> {
        let m = self.order.len();
        let (lkk, l) = self.factor(diag, off)?;
        // Forward: L y = g.
        let mut y: Vec<[f64; 3]> = g.to_vec();
        for k in 0..m {
            let yk = lower_solve(lkk.get(k)?, y.get(k)?);
            y[k] = yk;
            for (idx, &r) in self.cols.get(k)?.iter().enumerate() {
                let v = mul_vec(l.get(k)?.get(idx)?, &yk);
                let t = y.get_mut(r)?;
                for a in 0..3 {
                    t[a] -= v[a];
                }
            }
        }
        // Backward: Lᵀ x = y.
        let mut x = vec![[0.0; 3]; m];
        for k in (0..m).rev() {
            let mut t = *y.get(k)?;
            for (idx, &r) in self.cols.get(k)?.iter().enumerate() {
                let v = mul_t_vec(l.get(k)?.get(idx)?, x.get(r)?);
                for a in 0..3 {
                    t[a] -= v[a];
                }
            }
            x[k] = upper_solve_lt(lkk.get(k)?, &t);
        }
        let mut out = vec![[0.0; 3]; m];
        for (k, &v) in self.order.iter().enumerate() {
            *out.get_mut(v)? = *x.get(k)?;
        }
        out.iter().flatten().all(|v| v.is_finite()).then_some(out)
    }
}

fn quad(m: &Mat3, e: &[f64; 3]) -> f64 {
    let v = mul_vec(m, e);
    e[0] * v[0] + e[1] * v[1] + e[2] * v[2]
}

fn scale3(m: &Mat3, s: f64) -> Mat3 {
    m.map(|row| row.map(|v| v * s))
}

fn transpose(m: &Mat3) -> Mat3 {
    let mut t = ZERO3;
    for (r, row) in m.iter().enumerate() {
        for (c, v) in row.iter().enumerate() {
            t[c][r] = *v;
        }
    }
    t
}

fn mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut r = ZERO3;
    for i in 0..3 {
        for j in 0..3 {
            r[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    r
}

/// `aᵀ b`.
fn mul_t(a: &Mat3, b: &Mat3) -> Mat3 {
    mul(&transpose(a), b)
}

/// `a bᵀ`.
fn mul_bt(a: &Mat3, b: &Mat3) -> Mat3 {
    mul(a, &transpose(b))
}

fn mul_vec(a: &Mat3, v: &[f64; 3]) -> [f64; 3] {
    [
        a[0][0] * v[0] + a[0][1] * v[1] + a[0][2] * v[2],
        a[1][0] * v[0] + a[1][1] * v[1] + a[1][2] * v[2],
        a[2][0] * v[0] + a[2][1] * v[1] + a[2][2] * v[2],
    ]
}

/// `aᵀ v`.
fn mul_t_vec(a: &Mat3, v: &[f64; 3]) -> [f64; 3] {
    mul_vec(&transpose(a), v)
}

fn add_to(a: &mut Mat3, b: &Mat3) {
    for (ra, rb) in a.iter_mut().zip(b) {
        for (x, y) in ra.iter_mut().zip(rb) {
            *x += y;
        }
    }
}

fn sub_from(a: &mut Mat3, b: &Mat3) {
    for (ra, rb) in a.iter_mut().zip(b) {
        for (x, y) in ra.iter_mut().zip(rb) {
            *x -= y;
        }
    }
}

fn add_vec(a: &mut [f64; 3], b: &[f64; 3]) {
    for (x, y) in a.iter_mut().zip(b) {
        *x += y;
    }
}

/// Lower Cholesky factor of a symmetric 3×3 matrix; `None` unless positive definite.
fn chol3(a: &Mat3) -> Option<Mat3> {
    let mut l = ZERO3;
    for i in 0..3 {
        for j in 0..=i {
            let mut s = a[i][j];
            for (a, b) in l[i].iter().zip(&l[j]).take(j) {
                s -= a * b;
            }
            if i == j {
                if !(s > 0.0 && s.is_finite()) {
                    return None;
                }
                l[i][i] = s.sqrt();
            } else {
                l[i][j] = s / l[j][j];
            }
        }
    }
    Some(l)
}

/// `y` with `L y = b` (`L` lower triangular).
fn lower_solve(l: &Mat3, b: &[f64; 3]) -> [f64; 3] {
    let y0 = b[0] / l[0][0];
    let y1 = (b[1] - l[1][0] * y0) / l[1][1];
    let y2 = (b[2] - l[2][0] * y0 - l[2][1] * y1) / l[2][2];
    [y0, y1, y2]
}

/// `x` with `Lᵀ x = b` (`L` lower triangular).
fn upper_solve_lt(l: &Mat3, b: &[f64; 3]) -> [f64; 3] {
    let x2 = b[2] / l[2][2];
    let x1 = (b[1] - l[2][1] * x2) / l[1][1];
    let x0 = (b[0] - l[1][0] * x1 - l[2][0] * x2) / l[0][0];
    [x0, x1, x2]
}

/// `L⁻¹` of a lower triangular `L` (lower triangular too).
fn lower_inverse(l: &Mat3) -> Mat3 {
    let cols = [
        lower_solve(l, &[1.0, 0.0, 0.0]),
        lower_solve(l, &[0.0, 1.0, 0.0]),
        lower_solve(l, &[0.0, 0.0, 1.0]),
    ];
    transpose(&cols)
}

/// `A L⁻ᵀ`: each row `r` of the result solves `L rᵀ = (row of A)ᵀ`.
fn right_solve_lt(l: &Mat3, a: &Mat3) -> Mat3 {
    a.map(|row| lower_solve(l, &row))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rng(seed: u64) -> impl FnMut() -> f64 {
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        move || {
            // Sum of uniforms: roughly N(0, 1).
            let mut acc = 0.0;
            for _ in 0..12 {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                acc += (s >> 11) as f64 / (1u64 << 53) as f64;
            }
            acc - 6.0
        }
    }

    #[test]
    fn jacobians_match_finite_differences() {
        let e = Edge::diagonal(
            0,
            1,
            Pose2::new(0.7, -0.3, 0.4),
            0.1,
            0.05,
            Kernel::Quadratic,
            EdgeKind::Matched,
        );
        let xi = Pose2::new(1.0, 2.0, 0.3);
        let xj = Pose2::new(1.9, 2.1, 0.9);
        let (a, b) = jacobians(&e, &xi, &xj);
        let h = 1e-6;
        for k in 0..3 {
            let bump = |p: &Pose2, s: f64| {
                let mut q = *p;
                match k {
                    0 => q.x += s,
                    1 => q.y += s,
                    _ => q.theta += s,
                }
                q
            };
            let di: Vec<f64> = (0..3)
                .map(|r| {
                    (e.error(&bump(&xi, h), &xj)[r] - e.error(&bump(&xi, -h), &xj)[r]) / (2.0 * h)
                })
                .collect();
            let dj: Vec<f64> = (0..3)
                .map(|r| {
                    (e.error(&xi, &bump(&xj, h))[r] - e.error(&xi, &bump(&xj, -h))[r]) / (2.0 * h)
                })
                .collect();
            for r in 0..3 {
                assert!(
                    (a[r][k] - di[r]).abs() < 1e-6,
                    "A[{r}][{k}] {} vs {}",
                    a[r][k],
                    di[r]
                );
                assert!(
                    (b[r][k] - dj[r]).abs() < 1e-6,
                    "B[{r}][{k}] {} vs {}",
                    b[r][k],
                    dj[r]
                );
            }
        }
        // The error vanishes at the measurement.
        let xj_exact = xi.compose(&e.measurement);
        assert!(e.chi2(&xi, &xj_exact) < 1e-20);
    }

    #[test]
    fn the_sparse_factorisation_solves_like_a_dense_one() {
        // A random chain with a few long edges, solved sparsely and by dense Gaussian elimination.
        let mut r = rng(3);
        let n = 40;
        let mut adjacency = vec![Vec::new(); n];
        let mut pairs = Vec::new();
        for k in 1..n {
            pairs.push((k - 1, k));
        }
        for &(a, b) in &[(0, 30), (5, 37), (12, 25), (2, 39)] {
            pairs.push((a, b));
        }
        for &(a, b) in &pairs {
            adjacency[a].push(b);
            adjacency[b].push(a);
        }
        let sym = Symbolic::minimum_degree(&adjacency);
        let dense_n = 3 * n;
        let mut dense = vec![vec![0.0; dense_n]; dense_n];
        let mut diag = vec![ZERO3; n];
        let mut off: Vec<Vec<Mat3>> = sym.cols.iter().map(|c| vec![ZERO3; c.len()]).collect();
        for (k, d) in diag.iter_mut().enumerate() {
            for a in 0..3 {
                d[a][a] = 10.0 + r().abs();
                dense[3 * k + a][3 * k + a] = d[a][a];
            }
        }
        for &(a, b) in &pairs {
            let mut blk = ZERO3;
            for row in blk.iter_mut() {
                for v in row.iter_mut() {
                    *v = 0.5 * r();
                }
            }
            for i in 0..3 {
                for j in 0..3 {
                    dense[3 * a + i][3 * b + j] += blk[i][j];
                    dense[3 * b + j][3 * a + i] += blk[i][j];
                }
            }
            let (pa, pb) = (sym.pos[a], sym.pos[b]);
            let (row, col, block) = if pa > pb {
                (pa, pb, blk)
            } else {
                (pb, pa, transpose(&blk))
            };
            let idx = sym.find(col, row).unwrap();
            add_to(&mut off[col][idx], &block);
        }
        let g_var: Vec<[f64; 3]> = (0..n).map(|_| [r(), r(), r()]).collect();
        let diag_pos: Vec<Mat3> = sym.order.iter().map(|&v| diag[v]).collect();
        let g_pos: Vec<[f64; 3]> = sym.order.iter().map(|&v| g_var[v]).collect();
        let x = sym.solve(&diag_pos, &off, &g_pos).unwrap();
        // Dense check: H x = g.
        for row in 0..dense_n {
            let hx: f64 = (0..dense_n).map(|c| dense[row][c] * x[c / 3][c % 3]).sum();
            assert!(
                (hx - g_var[row / 3][row % 3]).abs() < 1e-9,
                "row {row}: {hx}"
            );
        }
        // A singular system is refused.
        let zero = vec![ZERO3; n];
        assert!(sym.solve(&zero, &off, &g_pos).is_none());
    }

    #[test]
    fn marginal_covariances_are_the_diagonal_blocks_of_the_inverse() {
        let (truth, mut g) = square_run(0.02, 5);
        for k in [40, 52, 63, 75] {
            let z = truth[k - 40].between(&truth[k]);
            g.add_edge(Edge::diagonal(
                k - 40,
                k,
                z,
                0.03,
                0.01,
                Kernel::Cauchy(4.0),
                EdgeKind::Loop,
            ));
        }
        g.optimize(&OptimizeConfig::default());
        let cov = g.marginal_covariances().unwrap();
        assert_eq!(cov.len(), g.len());
        assert_eq!(cov[0], ZERO3, "node 0 defines the map frame");
        // Column by column of H⁻¹ through the (dense-checked) solver.
        let sym = g.symbolic();
        let (diag, off, _) = g.normal_equations(&sym);
        let m = sym.order.len();
        for node in [1, 17, 40, 58, 80] {
            let v = node - 1;
            for a in 0..3 {
                let mut e = vec![[0.0; 3]; m];
                e[sym.pos[v]][a] = 1.0;
                let x = sym.solve(&diag, &off, &e).unwrap();
                for b in 0..3 {
                    let want = x[v][b];
                    let got = cov[node][b][a];
                    assert!(
                        (got - want).abs() <= 1e-9 * want.abs().max(1e-6),
                        "node {node} ({b},{a}): {got} against {want}"
                    );
                }
            }
        }
    }

    #[test]
    fn a_closed_loop_is_surer_than_an_open_one() {
        let sigma = |c: &Mat3| (c[0][0] + c[1][1]).sqrt();
        let (_, mut g) = square_run(0.0, 1);
        let open = g.marginal_covariances().unwrap();
        // Open chain: along the first side the error grows with every step. (Round a corner it
        // need not: a heading error moves a pose less as the path comes back towards the start.)
        assert!(open[..10].windows(2).all(|w| sigma(&w[1]) > sigma(&w[0])));
        assert!(sigma(&open[80]) > sigma(&open[40]));
        // Closing the first lap back onto the start (a closure that agrees with the poses, so that
        // its kernel takes it at full weight).
        let z = g.poses()[0].between(&g.poses()[40]);
        g.add_edge(Edge::diagonal(
            0,
            40,
            z,
            0.03,
            0.01,
            Kernel::Cauchy(4.0),
            EdgeKind::Loop,
        ));
        let closed = g.marginal_covariances().unwrap();
        assert!(sigma(&closed[40]) < 0.2 * sigma(&open[40]));
        // Halfway round the lap is where the closed loop is least sure.
        let worst = (1..=40).max_by(|&a, &b| sigma(&closed[a]).total_cmp(&sigma(&closed[b])));
        assert!(worst.is_some_and(|w| (15..=25).contains(&w)), "{worst:?}");
        // The second lap, never closed, grows again from there.
        assert!(sigma(&closed[80]) > sigma(&closed[50]));
    }

    /// A square loop driven twice, odometry with drift, closure edges back to the first lap.
    fn square_run(noise: f64, seed: u64) -> (Vec<Pose2>, PoseGraph) {
        let mut r = rng(seed);
        let mut truth = vec![Pose2::new(0.0, 0.0, 0.0)];
        for lap in 0..2 {
            for side in 0..4 {
                for step in 0..10 {
                    let turn = if step == 9 {
                        std::f64::consts::FRAC_PI_2
                    } else {
                        0.0
                    };
                    let _ = (lap, side);
                    let last = *truth.last().unwrap();
                    truth.push(last.compose(&Pose2::new(0.5, 0.0, turn)));
                }
            }
        }
        let mut g = PoseGraph::new();
        g.add_node(truth[0]);
        let mut estimate = truth[0];
        for k in 1..truth.len() {
            let d = truth[k - 1].between(&truth[k]);
            let noisy = Pose2::new(
                d.x * (1.0 + noise * r()),
                d.y + 0.5 * noise * r(),
                d.theta + 0.02 + noise * r(),
            );
            estimate = estimate.compose(&noisy);
            g.add_node(estimate);
            g.add_edge(Edge::diagonal(
                k - 1,
                k,
                noisy,
                0.05,
                0.03,
                Kernel::Quadratic,
                EdgeKind::Odometry,
            ));
        }
        (truth, g)
    }

    fn max_error(truth: &[Pose2], g: &PoseGraph) -> f64 {
        truth
            .iter()
            .zip(g.poses())
            .map(|(t, p)| (t.x - p.x).hypot(t.y - p.y))
            .fold(0.0, f64::max)
    }

    #[test]
    fn loop_closures_pull_a_drifted_square_back_into_shape() {
        let (truth, mut g) = square_run(0.01, 7);
        let before = max_error(&truth, &g);
        assert!(before > 1.0, "the odometry drifts: {before}");
        // Exact closures back to the first lap: the end of the first lap to its start, the second
        // lap to the first.
        for k in (40..truth.len()).step_by(5) {
            let z = truth[k - 40].between(&truth[k]);
            assert!(g.add_edge(Edge::diagonal(
                k - 40,
                k,
                z,
                0.02,
                0.01,
                Kernel::Cauchy(3.0),
                EdgeKind::Loop,
            )));
        }
        let report = g.optimize(&OptimizeConfig::default());
        let after = max_error(&truth, &g);
        assert!(
            report.solved && report.final_cost < report.initial_cost,
            "{report:?}"
        );
        // The first lap's own shape is only observed through its closure to the start, so the
        // drift spreads along it rather than vanishing.
        assert!(after < before / 10.0, "after {after} m (before {before} m)");
        for e in g.edges().iter().filter(|e| e.kind == EdgeKind::Loop) {
            assert!(
                g.edge_chi2(e) < 9.0,
                "closure {}→{}: χ² {}",
                e.from,
                e.to,
                g.edge_chi2(e)
            );
        }
        assert_eq!(
            g.pose(0),
            Some(truth[0]),
            "the first node stays where it is"
        );
    }

    #[test]
    fn one_wrong_closure_does_not_bend_the_map() {
        let (truth, mut g) = square_run(0.01, 11);
        for k in (41..truth.len()).step_by(5) {
            let z = truth[k - 40].between(&truth[k]);
            g.add_edge(Edge::diagonal(
                k - 40,
                k,
                z,
                0.02,
                0.01,
                Kernel::Cauchy(3.0),
                EdgeKind::Loop,
            ));
        }
        let mut clean = g.clone();
        clean.optimize(&OptimizeConfig::default());
        // A confident closure that claims node 60 sits 3 m away from node 15 in a wrong place.
        g.add_edge(Edge::diagonal(
            15,
            60,
            Pose2::new(3.0, 1.5, 1.0),
            0.02,
            0.01,
            Kernel::Cauchy(3.0),
            EdgeKind::Loop,
        ));
        g.optimize(&OptimizeConfig::default());
        let shift = clean
            .poses()
            .iter()
            .zip(g.poses())
            .map(|(a, b)| (a.x - b.x).hypot(a.y - b.y))
            .fold(0.0, f64::max);
        assert!(shift < 0.1, "the wrong closure moved the map by {shift} m");
        // With a quadratic kernel the same closure drags the map far.
        let mut naive = clean.clone();
        naive.add_edge(Edge::diagonal(
            15,
            60,
            Pose2::new(3.0, 1.5, 1.0),
            0.02,
            0.01,
            Kernel::Quadratic,
            EdgeKind::Loop,
        ));
        naive.optimize(&OptimizeConfig::default());
        let naive_shift = clean
            .poses()
            .iter()
            .zip(naive.poses())
            .map(|(a, b)| (a.x - b.x).hypot(a.y - b.y))
            .fold(0.0, f64::max);
        assert!(naive_shift > 0.5, "quadratic: {naive_shift} m");
    }

    #[test]
    fn bad_edges_are_refused_and_kernels_behave() {
        let mut g = PoseGraph::new();
        g.add_node(Pose2::default());
        g.add_node(Pose2::new(1.0, 0.0, 0.0));
        let ok = Edge::diagonal(
            0,
            1,
            Pose2::new(1.0, 0.0, 0.0),
            0.1,
            0.1,
            Kernel::Quadratic,
            EdgeKind::Matched,
        );
        assert!(g.add_edge(ok));
        assert!(!g.add_edge(Edge { to: 5, ..ok }));
        assert!(!g.add_edge(Edge { to: 0, ..ok }));
        assert!(!g.add_edge(Edge {
            measurement: Pose2::new(f64::NAN, 0.0, 0.0),
            ..ok
        }));
        assert_eq!(g.edges().len(), 1);
        for k in [Kernel::Huber(2.0), Kernel::Cauchy(2.0)] {
            assert!((k.cost(1.0) - 1.0).abs() < 0.2);
            assert!(k.cost(1e4) < 1e3);
            assert!(k.weight(1e4) < 0.05);
            assert!((k.weight(0.0) - 1.0).abs() < 1e-12);
        }
        // An empty or one-node graph optimises to itself.
        let mut one = PoseGraph::new();
        one.add_node(Pose2::new(1.0, 2.0, 3.0));
        assert!(one.optimize(&OptimizeConfig::default()).solved);
    }
}
