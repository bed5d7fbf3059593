//! The back end of `--pose-correction graph`: the incremental matcher's poses as nodes of a pose
//! graph, loop closures searched for against older parts of the map, verified, and the graph
//! optimised.
//!
//! - **Nodes**: one per scan the robot moved for (scans taken standing still are attached to the
//!   previous node). Each keeps its pose in the front end's frame (`local`), its end points for
//!   loop closing, and how far the robot had travelled when it was taken.
//! - **Sequential edges**: between consecutive nodes, the front end's relative motion, with the
//!   standard deviation of a matched step or, when the match was refused, of the odometry.
//! - **Loop closures**: every `closure_every` nodes the newest node is matched against the older
//!   nodes (at least `closure_min_travel_m` of travel behind it) that lie near its current estimate,
//!   one chain of consecutive nodes at a time, with the branch-and-bound search of [`super::closure`]
//!   in a window that grows with the distance travelled since the last accepted closure (the
//!   heading window: since the last one whose loop took in that chain's part of the run). A match is
//!   a *candidate*; it becomes a closure edge (robust kernel) only once verified: its score clears
//!   `closure_min_score`, and either it agrees with the map as it is (the implied correction is
//!   within `closure_agree_*`: a revisit that confirms the map) or a second candidate found later,
//!   at least `closure_confirm_travel_m` further on, agrees with it around the cycle the two form
//!   (`closure_agree_*` again): one match in a corridor or a repetitive room can be wrong, two
//!   independent ones that tell the same story rarely are. Unconfirmed candidates expire after
//!   `closure_pending` searches (rejected).
//! - **Optimisation**: after each accepted batch ([`super::graph`], sparse Levenberg–Marquardt with
//!   a Cauchy kernel on closures). A closure whose error stays far beyond its expected size after
//!   the optimisation is disowned by the rest of the graph: it is removed (rejected) and the graph
//!   re-optimised.

use std::collections::HashMap;
use std::sync::Arc;

use crate::mapping::geometry::{Pose2, normalize_angle};
use crate::mapping::icp::{ReferenceScan, SCAN_TO_SCAN};

use super::ScanMatchConfig;
use super::closure::{FieldScratch, LikelihoodField};
use super::graph::{Edge, EdgeKind, Kernel, OptimizeConfig, PoseGraph};

/// Largest likelihood field built for one closure search (cells): 4000 × 4000 at 5 cm is 200 m.
const MAX_FIELD_CELLS: usize = 16_000_000;

/// One graph node.
#[derive(Clone, Debug)]
struct Node {
    /// Pose in the front end's frame.
    local: Pose2,
    /// End points for loop closing, sensor frame.
    points: Arc<[(f64, f64)]>,
    /// Distance travelled (front end) when the node was made.
    travel: f64,
}

/// A loop-closure match waiting for confirmation.
#[derive(Clone, Copy, Debug)]
struct Candidate {
    query: usize,
    anchor: usize,
    /// Pose of `query` in the frame of `anchor`.
    measurement: Pose2,
    information: [[f64; 3]; 3],
    /// Search number at which it was found.
    found_at: u64,
}

/// Counts of the back end.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct GraphStats {
    /// Graph nodes.
    pub nodes: u64,
    /// Closure searches run.
    pub closure_searches: u64,
    /// Closures that became edges (and stayed after optimisation).
    pub closures_accepted: u64,
    /// Closure matches refused: unconfirmed, inconsistent, or disowned by the optimisation.
    pub closures_rejected: u64,
    /// Optimisations run.
    pub optimizations: u64,
}

/// The pose graph of one run, with the per-scan bookkeeping.
#[derive(Clone, Debug)]
pub struct GraphSlam {
    config: ScanMatchConfig,
    graph: PoseGraph,
    nodes: Vec<Node>,
    /// For each scan: its node, and its pose in that node's frame.
    scans: Vec<(usize, Pose2)>,
    /// Front-end travel at the last accepted closure (or the start).
    travel_at_closure: f64,
    /// Accepted closures as (anchor's travel, query's travel), in the order accepted.
    closed: Vec<(f64, f64)>,
    /// Travel of the latest scan.
    travel: f64,
    last_local: Option<Pose2>,
    nodes_since_search: u32,
    pending: Vec<Candidate>,
    /// Bumped whenever an optimisation moved the poses.
    generation: u64,
    stats: GraphStats,
    /// Buffers the closure searches' fields reuse.
    field_scratch: FieldScratch,
}

/// How far a pose may be off (one standard deviation), relative to the start of the run.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PoseSigma {
    /// Position, along the direction it is least sure of, metres.
    pub position_m: f64,
    /// Heading, radians.
    pub heading_rad: f64,
}

/// How the front end placed a scan, for the sequential edge.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepQuality {
    /// Standard deviation of the step's translation, metres.
    pub sigma_m: f64,
    /// Standard deviation of its rotation, radians.
    pub sigma_rad: f64,
    /// True when the step is the odometry's (the match was refused or impossible).
    pub odometry: bool,
}

impl GraphSlam {
    /// An empty graph.
    pub fn new(config: ScanMatchConfig) -> Self {
        Self {
            config,
            graph: PoseGraph::new(),
            nodes: Vec::new(),
            scans: Vec::new(),
            travel_at_closure: 0.0,
            closed: Vec::new(),
            travel: 0.0,
            last_local: None,
            nodes_since_search: 0,
            pending: Vec::new(),
            generation: 0,
            stats: GraphStats::default(),
            field_scratch: FieldScratch::default(),
        }
    }

    /// The settings.
    pub fn config(&self) -> &ScanMatchConfig {
        &self.config
    }

    /// Counts so far.
    pub fn stats(&self) -> &GraphStats {
        &self.stats
    }

    /// The graph (nodes and edges).
    pub fn graph(&self) -> &PoseGraph {
        &self.graph
    }

    /// Bumped each time an optimisation moved the poses of earlier scans.
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Number of scans added.
    pub fn scans(&self) -> usize {
        self.scans.len()
    }

    /// The current (optimised) pose of scan `k` in the map frame.
    pub fn scan_pose(&self, k: usize) -> Option<Pose2> {
        let &(node, offset) = self.scans.get(k)?;
        Some(self.graph.pose(node)?.compose(&offset))
    }

    /// The current pose of every scan, in order.
    pub fn scan_poses(&self) -> Vec<Pose2> {
        (0..self.scans.len())
            .filter_map(|k| self.scan_pose(k))
            .collect()
    }

    /// Adds a scan placed by the front end at `local` (its frame) with the given step quality, with
    /// its end points (sensor frame) for loop closing; may search for a loop closure and optimise.
    /// Returns the scan's pose in the map frame.
    pub fn add_scan(&mut self, local: Pose2, step: StepQuality, points: Vec<(f64, f64)>) -> Pose2 {
        let Some(last_local) = self.last_local else {
            // The first scan anchors the map frame where the front end put it.
            self.last_local = Some(local);
            self.push_node(local, local, points);
            self.scans.push((0, Pose2::default()));
            return local;
        };
        let d = last_local.between(&local);
        self.travel += d.x.hypot(d.y);
        self.last_local = Some(local);
        let Some((node, node_local)) = self
            .nodes
            .len()
            .checked_sub(1)
            .and_then(|k| Some((k, self.nodes.get(k)?.local)))
        else {
            return local;
        };
        let since_node = node_local.between(&local);
        let moved = since_node.x.hypot(since_node.y) >= self.config.node_min_distance
            || since_node.theta.abs() >= self.config.node_min_angle;
        let Some(node_pose) = self.graph.pose(node) else {
            return local;
        };
        if !moved {
            // Standing still: attached to the last node, no new variables.
            self.scans.push((node, since_node));
            return node_pose.compose(&since_node);
        }
        let pose = node_pose.compose(&since_node);
        let new = self.push_node(local, pose, points);
        let kind = if step.odometry {
            EdgeKind::Odometry
        } else {
            EdgeKind::Matched
        };
        self.graph.add_edge(Edge::diagonal(
            node,
            new,
            since_node,
            step.sigma_m,
            step.sigma_rad,
            Kernel::Quadratic,
            kind,
        ));
        self.scans.push((new, Pose2::default()));
        self.nodes_since_search += 1;
        if self.config.closure_every > 0 && self.nodes_since_search >= self.config.closure_every {
            self.nodes_since_search = 0;
            self.search_closure(new);
        }
        self.graph.pose(new).unwrap_or(pose)
    }

    fn push_node(&mut self, local: Pose2, pose: Pose2, points: Vec<(f64, f64)>) -> usize {
        self.nodes.push(Node {
            local,
            points: points.into(),
            travel: self.travel,
        });
        self.stats.nodes += 1;
        self.graph.add_node(pose)
    }

    /// Half-width of the translation window for a node at `travel`: grows with the travel since
    /// the last accepted closure.
    fn translation_window(&self, travel: f64) -> f64 {
        let c = &self.config;
        let since = (travel - self.travel_at_closure).max(0.0);
        (c.closure_window_m + c.closure_window_per_m * since).min(c.closure_window_max_m)
    }

    /// Half-width of the heading window for a node at `travel` against old nodes up to
    /// `old_travel`: grows with the travel since the last accepted closure whose loop took in
    /// that part of the run (its anchor at or before it). A small loop closed since then, away
    /// from it, says nothing of a heading lost against it: a turn in place matched 8° off on
    /// the Intel drift check kept its error to the end of the log, as every later closure was
    /// onto nodes after the turn and kept the heading window at its base (then 3°).
    fn angle_window(&self, travel: f64, old_travel: f64) -> f64 {
        let c = &self.config;
        let closed_at = self
            .closed
            .iter()
            .filter(|&&(anchor, _)| anchor <= old_travel)
            .map(|&(_, query)| query)
            .fold(0.0, f64::max);
        let since = (travel - closed_at).max(0.0);
        (c.closure_angle_rad + c.closure_angle_per_m * since).min(c.closure_angle_max_rad)
    }

    /// How far each scan's pose may be off, as the optimised graph itself believes it: the
    /// standard deviation of its position along the worst direction (metres) and of its heading
    /// (radians), relative to the first scan (the map frame). A scan taken standing still has its
    /// node's. `None` when the graph cannot say (a node no edge ties down).
    pub fn scan_sigmas(&self) -> Option<Vec<PoseSigma>> {
        // The end-of-run alignment measures again what the chain and the closures measured, from
        // the same scans: counted as new evidence its edges would make the graph several times
        // surer than its errors allow (on the re-cast Intel check, 69–100 % of poses within 3σ
        // instead of 84–100 %). They move the poses; the account is the rest's (98–100 % there).
        // The copy costs little beside the factorisation (CSAIL: 1863 nodes, about 2200 edges).
        let mut evidence = self.graph.clone();
        evidence.retain_edges(|e| e.kind != EdgeKind::Aligned);
        let cov = evidence.marginal_covariances()?;
        let of_node: Vec<PoseSigma> = cov
            .iter()
            .map(|c| {
                // Largest eigenvalue of the symmetric 2×2 position block.
                let (a, b, d) = (c[0][0], c[0][1], c[1][1]);
                let half_trace = 0.5 * (a + d);
                let lambda = half_trace + (0.25 * (a - d) * (a - d) + b * b).sqrt();
                PoseSigma {
                    position_m: lambda.max(0.0).sqrt(),
                    heading_rad: c[2][2].max(0.0).sqrt(),
                }
            })
            .collect();
        self.scans
            .iter()
            .map(|&(node, _)| of_node.get(node).copied())
            .collect()
    }

    /// The correction a candidate asks of the graph as it stands: where it puts the query,
    /// relative to where the graph has it.
    fn correction(&self, c: &Candidate) -> Option<Pose2> {
        let (a, q) = (self.graph.pose(c.anchor)?, self.graph.pose(c.query)?);
        Some(q.between(&a.compose(&c.measurement)))
    }

    /// Runs one closure search for `query`, then accepts, keeps pending or rejects.
    fn search_closure(&mut self, query: usize) {
        self.stats.closure_searches += 1;
        let search = self.stats.closure_searches;
        // Expire unconfirmed candidates.
        let pending = self.config.closure_pending.max(1);
        let before = self.pending.len();
        self.pending
            .retain(|c| search.saturating_sub(c.found_at) <= u64::from(pending));
        self.stats.closures_rejected += (before - self.pending.len()) as u64;
        let mut scratch = std::mem::take(&mut self.field_scratch);
        let candidate = self.find_candidate(query, search, &mut scratch);
        self.field_scratch = scratch;
        let Some(candidate) = candidate else {
            return;
        };
        if tracing::enabled!(tracing::Level::TRACE)
            && let Some(d) = self.correction(&candidate)
        {
            tracing::trace!(
                "closure candidate: node {} onto node {}, correction {:.3} m, {:.2}°, {} pending",
                candidate.query,
                candidate.anchor,
                d.x.hypot(d.y),
                normalize_angle(d.theta).to_degrees(),
                self.pending.len()
            );
        }
        let agrees = self
            .correction(&candidate)
            .is_some_and(|d| self.small(&d, candidate.query, candidate.query));
        if agrees {
            // A revisit that confirms the map as it is: take it, and the pending ones it agrees with.
            let confirmed: Vec<Candidate> = std::mem::take(&mut self.pending)
                .into_iter()
                .filter(|p| {
                    let ok = self.cycle_consistent(p, &candidate);
                    if !ok {
                        self.stats.closures_rejected += 1;
                    }
                    ok
                })
                .collect();
            self.accept(&[&confirmed[..], &[candidate]].concat());
            return;
        }
        let partner = self
            .pending
            .iter()
            .rposition(|p| self.independent(p, &candidate) && self.cycle_consistent(p, &candidate));
        match partner {
            Some(k) => {
                let p = self.pending.remove(k);
                let others = std::mem::take(&mut self.pending);
                // The ones that contradict the pair are dropped.
                let mut batch = vec![p, candidate];
                for o in others {
                    if self.cycle_consistent(&o, &candidate) {
                        batch.push(o);
                    } else {
                        self.stats.closures_rejected += 1;
                    }
                }
                self.accept(&batch);
            }
            None => self.pending.push(candidate),
        }
    }

    /// True when a correction `d` (of node `to` relative to what the graph says) is small enough to
    /// agree with the graph: within `closure_agree_m` + `closure_agree_per_m` × the travel between
    /// the nodes (and the same for the heading).
    fn small(&self, d: &Pose2, from: usize, to: usize) -> bool {
        let c = &self.config;
        let travel = match (self.nodes.get(from), self.nodes.get(to)) {
            (Some(a), Some(b)) => (b.travel - a.travel).abs(),
            _ => 0.0,
        };
        d.x.hypot(d.y) <= c.closure_agree_m + c.closure_agree_per_m * travel
            && normalize_angle(d.theta).abs()
                <= c.closure_agree_rad + c.closure_agree_rad_per_m * travel
    }

    /// Two candidates whose queries lie `closure_confirm_travel_m` or more of travel apart, so that
    /// they are independent evidence rather than one pass's drift seen twice.
    fn independent(&self, a: &Candidate, b: &Candidate) -> bool {
        match (self.nodes.get(a.query), self.nodes.get(b.query)) {
            (Some(p), Some(q)) => {
                (q.travel - p.travel).abs() >= self.config.closure_confirm_travel_m
            }
            _ => false,
        }
    }

    /// Two candidates tell the same story: going around the cycle anchor₁ → query₁ (closure 1) →
    /// query₂ (front end) → anchor₂ (closure 2, backwards) → anchor₁ (old map) ends where it started.
    fn cycle_consistent(&self, a: &Candidate, b: &Candidate) -> bool {
        let pose = |n: usize| self.graph.pose(n);
        let (Some(a1), Some(q1), Some(a2), Some(q2)) =
            (pose(a.anchor), pose(a.query), pose(b.anchor), pose(b.query))
        else {
            return false;
        };
        let predicted = a2
            .between(&a1)
            .compose(&a.measurement)
            .compose(&q1.between(&q2));
        self.small(&predicted.between(&b.measurement), a.query, b.query)
    }

    /// Matches `query` against the old nodes near it; the best verified-by-score match.
    fn find_candidate(
        &self,
        query: usize,
        search: u64,
        scratch: &mut FieldScratch,
    ) -> Option<Candidate> {
        let c = &self.config;
        let q = self.nodes.get(query)?;
        let q_pose = self.graph.pose(query)?;
        let lin = self.translation_window(q.travel);
        let reach = lin + c.closure_reach_m;
        // Old nodes near the query's estimate.
        let near: Vec<(usize, f64)> = self
            .nodes
            .iter()
            .enumerate()
            .take(query)
            .filter(|(_, n)| q.travel - n.travel >= c.closure_min_travel_m)
            .filter_map(|(k, _)| {
                let p = self.graph.pose(k)?;
                let d = (p.x - q_pose.x).hypot(p.y - q_pose.y);
                (d <= reach).then_some((k, d))
            })
            .collect();
        if near.is_empty() {
            return None;
        }
        // Chains of consecutive nodes (gaps of a few nodes allowed), nearest first.
        let mut chains: Vec<Vec<(usize, f64)>> = Vec::new();
        for &(k, d) in &near {
            match chains.last_mut() {
                Some(ch) if ch.last().is_some_and(|&(j, _)| k <= j + 3) => ch.push((k, d)),
                _ => chains.push(vec![(k, d)]),
            }
        }
        let nearest =
            |ch: &Vec<(usize, f64)>| ch.iter().map(|&(_, d)| d).fold(f64::INFINITY, f64::min);
        chains.sort_by(|a, b| nearest(a).total_cmp(&nearest(b)));
        let query_points = subsample(&q.points, c.closure_points as usize);
        if query_points.len() < c.min_points as usize {
            return None;
        }
        let mut best: Option<(f64, Candidate)> = None;
        for chain in chains.iter().take(c.closure_chains.max(1) as usize) {
            // The nodes of the chain nearest the query, at most `closure_nodes`.
            let mut members = chain.clone();
            members.sort_by(|a, b| a.1.total_cmp(&b.1));
            members.truncate(c.closure_nodes.max(1) as usize);
            let newest = members
                .iter()
                .filter_map(|&(k, _)| Some(self.nodes.get(k)?.travel))
                .fold(0.0, f64::max);
            let ang = self.angle_window(q.travel, newest);
            // Only the old points the query's can reach: the field stays a few hundred thousand
            // cells whatever the extent of the old scans.
            let half = c.closure_max_range + lin + 3.0 * c.closure_field_sigma_m;
            let mut points_in_map = Vec::new();
            for &(k, _) in &members {
                let (Some(n), Some(p)) = (self.nodes.get(k), self.graph.pose(k)) else {
                    continue;
                };
                points_in_map.extend(
                    n.points
                        .iter()
                        .map(|&(x, y)| p.transform_point(x, y))
                        .filter(|&(x, y)| {
                            (x - q_pose.x).abs() <= half && (y - q_pose.y).abs() <= half
                        }),
                );
            }
            let depth =
                ((2.0 * lin / c.closure_resolution).max(1.0).log2().ceil() as u32).clamp(1, 8);
            let Some(field) = LikelihoodField::new_in(
                &points_in_map,
                c.closure_resolution,
                c.closure_field_sigma_m,
                depth,
                MAX_FIELD_CELLS,
                scratch,
            ) else {
                continue;
            };
            let found = field
                .search(&query_points, &q_pose, lin, ang, c.closure_min_score)
                .map(|m| {
                    // Refined on every point, scored again.
                    let (pose, curvature) = field.refine(&q.points, &m.pose);
                    (pose, curvature, field.score(&q.points, &pose))
                });
            field.recycle(scratch);
            tracing::trace!(
                "closure search: node {query} against nodes {}..={} ({} points), window ±{lin:.2} m, \
                 ±{:.1}°: {}",
                members.iter().map(|m| m.0).min().unwrap_or(0),
                members.iter().map(|m| m.0).max().unwrap_or(0),
                points_in_map.len(),
                ang.to_degrees(),
                found
                    .as_ref()
                    .map_or("no match".to_owned(), |f| format!("score {:.2}", f.2))
            );
            let Some((pose, curvature, score)) = found else {
                continue;
            };
            if score < c.closure_min_score {
                continue;
            }
            // The anchor: the chain node nearest the matched pose.
            let anchor = members
                .iter()
                .filter_map(|&(k, _)| {
                    let p = self.graph.pose(k)?;
                    Some((k, (p.x - pose.x).hypot(p.y - pose.y)))
                })
                .min_by(|a, b| a.1.total_cmp(&b.1))?
                .0;
            let anchor_pose = self.graph.pose(anchor)?;
            let candidate = Candidate {
                query,
                anchor,
                measurement: anchor_pose.between(&pose),
                information: closure_information(&curvature, &pose, c),
                found_at: search,
            };
            if best.is_none_or(|(s, _)| score > s) {
                best = Some((score, candidate));
            }
        }
        best.map(|(_, c)| c)
    }

    /// Adds verified closures, optimises, and removes any the optimisation disowns.
    fn accept(&mut self, batch: &[Candidate]) {
        let delta = self.config.closure_kernel;
        let mut added = 0u64;
        for c in batch {
            // What the closure says against the graph as it stands: the size of the correction
            // it asks for is what a reader of a bent map wants to see (RUST_LOG=debug).
            if tracing::enabled!(tracing::Level::DEBUG)
                && let Some(d) = self.correction(c)
            {
                tracing::debug!(
                    "loop closure: node {} onto node {} (batch of {}), correction {:.3} m, {:.2}°",
                    c.query,
                    c.anchor,
                    batch.len(),
                    d.x.hypot(d.y),
                    normalize_angle(d.theta).to_degrees()
                );
            }
            if self.graph.add_edge(Edge {
                from: c.anchor,
                to: c.query,
                measurement: c.measurement,
                information: c.information,
                kernel: Kernel::Cauchy(delta),
                kind: EdgeKind::Loop,
            }) {
                added += 1;
            }
        }
        if added == 0 {
            return;
        }
        self.optimize();
        // Closures whose error stays far beyond the kernel are outvoted by the rest of the graph.
        let limit = self.config.closure_outlier_chi2;
        let outliers: Vec<Edge> = self
            .graph
            .edges()
            .iter()
            .filter(|e| e.kind == EdgeKind::Loop && self.graph.edge_chi2(e) > limit)
            .copied()
            .collect();
        if !outliers.is_empty() {
            for o in &outliers {
                tracing::debug!(
                    "loop closure: node {} onto node {} disowned by the optimised graph (χ² {:.1})",
                    o.to,
                    o.from,
                    self.graph.edge_chi2(o)
                );
            }
            self.graph
                .retain_edges(|e| !(e.kind == EdgeKind::Loop && outliers.contains(e)));
            self.stats.closures_rejected += outliers.len() as u64;
            self.optimize();
        }
        let accepted = added.saturating_sub(
            outliers
                .iter()
                .filter(|o| batch.iter().any(|c| c.query == o.to && c.anchor == o.from))
                .count() as u64,
        );
        self.stats.closures_accepted += accepted;
        for c in batch {
            let disowned = outliers
                .iter()
                .any(|o| c.query == o.to && c.anchor == o.from);
            if !disowned
                && let (Some(a), Some(q)) = (self.nodes.get(c.anchor), self.nodes.get(c.query))
            {
                self.closed.push((a.travel, q.travel));
            }
        }
        if accepted > 0
            && let Some(last) = self.nodes.last()
        {
            self.travel_at_closure = last.travel;
        }
    }

    /// Optimises the whole graph.
    pub fn optimize(&mut self) {
        let config = OptimizeConfig {
            max_iterations: self.config.optimize_iterations,
            ..OptimizeConfig::default()
        };
        let report = self.graph.optimize(&config);
        self.stats.optimizations += 1;
        if report.final_cost < report.initial_cost {
            self.generation += 1;
        }
    }
}

impl GraphSlam {
    /// The end-of-run alignment (`refine_*`): every node's scan is aligned by point-to-line ICP
    /// ([`crate::mapping::icp`]) onto the scans of up to `refine_partners` older nodes near it,
    /// from where the optimised graph puts them; each alignment becomes an edge (robust kernel,
    /// weaker along a corridor) and the graph is optimised again. Any such edges of an earlier
    /// call are replaced. Returns the edges added.
    ///
    /// Why: between closures a node's heading is the chain's, and the chain's steps err by about
    /// 0.3° at turns; a relation 15 m long is turned by that. The closures tie a node to the old
    /// map every few nodes; the alignment ties every node to every scan around it, at ICP's
    /// precision (docs/scan-matching.md, "The end-of-run alignment").
    pub fn refine(&mut self) -> u64 {
        let c = self.config;
        let mut added = 0;
        if c.refine_partners == 0 || self.nodes.len() < 2 {
            return added;
        }
        for _ in 0..c.refine_rounds {
            self.graph.retain_edges(|e| e.kind != EdgeKind::Aligned);
            let edges = self.alignment_edges(&c);
            added = edges.len() as u64;
            for e in edges {
                self.graph.add_edge(e);
            }
            self.optimize();
        }
        tracing::debug!("end-of-run alignment: {added} edges");
        added
    }

    /// The alignment edges at the graph's current poses (see [`GraphSlam::refine`]).
    fn alignment_edges(&self, c: &ScanMatchConfig) -> Vec<Edge> {
        let poses = self.graph.poses();
        // Nodes by square of `radius`, for the partner search.
        let radius = c.refine_radius_m;
        let square = |p: &Pose2| ((p.x / radius).floor() as i64, (p.y / radius).floor() as i64);
        let mut by_square: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
        for (k, p) in poses.iter().enumerate() {
            by_square.entry(square(p)).or_default().push(k);
        }
        let gap = c.refine_min_gap.max(1) as usize;
        // (partner, node): each node's nearest older nodes.
        let mut pairs: Vec<(usize, usize)> = Vec::new();
        let mut near: Vec<(f64, usize)> = Vec::new();
        for (i, pose) in poses.iter().enumerate() {
            let (si, sj) = square(pose);
            near.clear();
            for di in -1..=1 {
                for dj in -1..=1 {
                    for &j in by_square.get(&(si + di, sj + dj)).into_iter().flatten() {
                        let Some(q) = poses.get(j) else { continue };
                        let d = (q.x - pose.x).hypot(q.y - pose.y);
                        if j + gap <= i && d <= radius {
                            near.push((d, j));
                        }
                    }
                }
            }
            near.sort_by(|a, b| a.0.total_cmp(&b.0));
            pairs.extend(
                near.iter()
                    .take(c.refine_partners as usize)
                    .map(|&(_, j)| (j, i)),
            );
        }
        // One partner's reference at a time, for all the nodes that align onto it: memory stays
        // that of one scan, whatever the length of the run.
        pairs.sort_unstable();
        let mut edges = Vec::new();
        let mut reference: Option<(usize, ReferenceScan)> = None;
        for (j, i) in pairs {
            let (Some(anchor), Some(pose), Some(partner), Some(node)) = (
                poses.get(j),
                poses.get(i),
                self.nodes.get(j),
                self.nodes.get(i),
            ) else {
                continue;
            };
            if reference.as_ref().is_none_or(|(k, _)| *k != j) {
                reference = Some((j, ReferenceScan::new(&partner.points, anchor)));
            }
            let Some((_, scan)) = &reference else {
                continue;
            };
            let query = subsample(&node.points, c.refine_points as usize);
            let Some(r) = scan.refine(&query, pose, &SCAN_TO_SCAN) else {
                continue;
            };
            edges.push(Edge {
                from: j,
                to: i,
                measurement: anchor.between(&r.pose),
                information: edge_information(
                    &r.curvature,
                    &r.pose,
                    c.refine_sigma_m,
                    c.refine_sigma_rad,
                ),
                kernel: Kernel::Cauchy(c.closure_kernel),
                kind: EdgeKind::Aligned,
            });
        }
        edges
    }
}

/// The information of a closure: `closure_sigma_*` in the directions the field pins, weaker along
/// directions it hardly pins (a corridor), from the curvature's translation block.
fn closure_information(
    curvature: &[[f64; 3]; 3],
    pose: &Pose2,
    c: &ScanMatchConfig,
) -> [[f64; 3]; 3] {
    edge_information(curvature, pose, c.closure_sigma_m, c.closure_sigma_rad)
}

/// An edge's information: `sigma_m` in the directions the curvature pins, weaker along directions it
/// hardly pins, `sigma_rad` in heading.
fn edge_information(
    curvature: &[[f64; 3]; 3],
    pose: &Pose2,
    sigma_m: f64,
    sigma_rad: f64,
) -> [[f64; 3]; 3] {
    let it = 1.0 / (sigma_m * sigma_m);
    let ir = 1.0 / (sigma_rad * sigma_rad);
    // Translation block of the curvature (map frame), normalised by its largest eigenvalue.
    let (a, b, d) = (curvature[0][0], curvature[0][1], curvature[1][1]);
    let tr = a + d;
    let disc = ((a - d) * (a - d) + 4.0 * b * b).sqrt();
    let l_max = 0.5 * (tr + disc);
    let info_map = if l_max > 0.0 && l_max.is_finite() {
        // Each eigenvalue ratio is floored so that a corridor still constrains a little along it.
        let l_min = 0.5 * (tr - disc);
        let ratio = (l_min / l_max).clamp(0.01, 1.0);
        // Eigenvector of l_max.
        let (vx, vy) = if b.abs() > 1e-12 {
            let v = (l_max - d, b);
            let n = v.0.hypot(v.1);
            (v.0 / n, v.1 / n)
        } else if a >= d {
            (1.0, 0.0)
        } else {
            (0.0, 1.0)
        };
        // it·(v vᵀ + ratio · w wᵀ), w ⊥ v.
        let (wx, wy) = (-vy, vx);
        [
            [
                it * (vx * vx + ratio * wx * wx),
                it * (vx * vy + ratio * wx * wy),
            ],
            [
                it * (vx * vy + ratio * wx * wy),
                it * (vy * vy + ratio * wy * wy),
            ],
        ]
    } else {
        [[it * 0.01, 0.0], [0.0, it * 0.01]]
    };
    // The edge's error is in the frame of the measurement (anchor frame rotated by the measurement's
    // heading, i.e. the query's frame): rotate the map-frame block by the query's heading.
    let (s, co) = pose.theta.sin_cos();
    // R = rotation map ← query; info_query = Rᵀ info_map R.
    let r = [[co, -s], [s, co]];
    let mut q = [[0.0; 2]; 2];
    for i in 0..2 {
        for j in 0..2 {
            let mut acc = 0.0;
            for k in 0..2 {
                for l in 0..2 {
                    acc += r[k][i] * info_map[k][l] * r[l][j];
                }
            }
            q[i][j] = acc;
        }
    }
    [
        [q[0][0], q[0][1], 0.0],
        [q[1][0], q[1][1], 0.0],
        [0.0, 0.0, ir],
    ]
}

/// An even subsample of at most `n` points.
fn subsample(points: &[(f64, f64)], n: usize) -> Vec<(f64, f64)> {
    let n = n.max(1);
    if points.len() > n {
        (0..n)
            .filter_map(|k| points.get(k * points.len() / n).copied())
            .collect()
    } else {
        points.to_vec()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn candidates_from_one_stretch_of_travel_do_not_confirm_each_other() {
        let mut slam = GraphSlam::new(ScanMatchConfig::default());
        let step = StepQuality {
            sigma_m: 0.01,
            sigma_rad: 0.001,
            odometry: false,
        };
        // A node every 0.1 m along a straight line.
        for k in 0..60 {
            slam.add_scan(Pose2::new(0.1 * f64::from(k), 0.0, 0.0), step, Vec::new());
        }
        assert_eq!(slam.stats().nodes, 60);
        let candidate = |query| Candidate {
            query,
            anchor: 0,
            measurement: Pose2::default(),
            information: [[0.0; 3]; 3],
            found_at: 0,
        };
        // 1 m apart: one pass's drift seen twice. 3 m: independent (the default asks for 2 m).
        assert!(!slam.independent(&candidate(10), &candidate(20)));
        assert!(slam.independent(&candidate(10), &candidate(40)));
        assert!(slam.independent(&candidate(40), &candidate(10)));
        // A node that does not exist confirms nothing.
        assert!(!slam.independent(&candidate(10), &candidate(1000)));
    }

    /// A room's scans (exact, 361 beams) from a drive along it, placed by a chain whose steps
    /// each turn 0.3° too far (as the Intel check's steps err at turns): the heading error grows
    /// along the chain, and no closure is there to stop it. The end-of-run alignment ties every
    /// scan to the ones around it and takes most of it out; the graph's account of its error is
    /// the chain's, not made surer by measuring the same scans twice.
    #[test]
    fn the_end_of_run_alignment_takes_out_a_heading_error_the_chain_gathered() {
        use crate::mapping::icp::tests::{cast, room};
        let walls = room();
        let truth: Vec<Pose2> = (0..30)
            .map(|k| {
                Pose2::new(
                    -1.0 + 0.25 * f64::from(k),
                    -1.5 + 0.05 * f64::from(k),
                    0.02 * f64::from(k),
                )
            })
            .collect();
        let scan_of = |p: &Pose2| -> Vec<(f64, f64)> {
            (0..361)
                .filter_map(|k| {
                    let a =
                        -std::f64::consts::FRAC_PI_2 + std::f64::consts::PI * f64::from(k) / 360.0;
                    let r = cast((p.x, p.y), p.theta + a, &walls)?;
                    Some((r * a.cos(), r * a.sin()))
                })
                .collect()
        };
        let step = StepQuality {
            sigma_m: 0.02,
            sigma_rad: 0.005,
            odometry: false,
        };
        let run = |config: ScanMatchConfig| {
            let mut slam = GraphSlam::new(config);
            let mut local = truth[0];
            for (k, p) in truth.iter().enumerate() {
                if k > 0 {
                    let d = truth[k - 1].between(p);
                    local = local.compose(&Pose2::new(d.x, d.y, d.theta + 0.3f64.to_radians()));
                }
                slam.add_scan(local, step, scan_of(p));
            }
            let edges = slam.refine();
            let worst = slam
                .scan_poses()
                .iter()
                .zip(&truth)
                .map(|(p, t)| normalize_angle(p.theta - t.theta).abs().to_degrees())
                .fold(0.0, f64::max);
            (edges, worst, slam.scan_sigmas().unwrap())
        };
        let config = ScanMatchConfig {
            closure_every: 0,
            ..ScanMatchConfig::default()
        };
        let (none, drifted, chain_sigmas) = run(ScanMatchConfig {
            refine_partners: 0,
            ..config
        });
        assert_eq!(none, 0);
        assert!(drifted > 8.0, "the chain drifts: {drifted}°");
        let (edges, aligned, sigmas) = run(config);
        assert!(edges > 100, "{edges} alignment edges");
        assert!(aligned < 0.2 * drifted, "{aligned}° against {drifted}°");
        // The account: the chain's (the same to a few per cent: the poses it is taken at moved).
        for (a, b) in sigmas.iter().zip(&chain_sigmas) {
            assert!(
                (a.heading_rad - b.heading_rad).abs() <= 0.05 * b.heading_rad + 1e-9,
                "{a:?} against {b:?}"
            );
        }
    }
}
