//! The state the EM carries: the problem (fixed inputs and derived constants), the
//! model Θ (π, μ, Σ, σ) and the frames of the sliding window (T^t, α^t).

use crate::geometry::{Aabb, Frame, Real, RigidTransform, Vec3};

use super::params::{AUTO_INITIAL_PARTS, SolverParams};
use super::spatial::SpatialGaussian;

/// Fixed inputs and the constants derived from them.
#[derive(Debug)]
pub(crate) struct Problem<'a> {
    /// Reference vertices `X_v`.
    pub x: &'a [Vec3],
    /// All frames of the sequence.
    pub frames: &'a [Frame],
    pub params: &'a SolverParams,
    /// What the solve runs, from `params.clusters`.
    pub stages: Stages,
    /// Number of part slots K (`stages.k`).
    pub k: usize,
    /// Diagonal of the reference bounding box: the unit of σ floors and resets.
    pub diag: Real,
    /// `log Vol` of the reference space: the reference bounding box, with a margin.
    pub log_vol_ref: Real,
    /// `log Vol^t` of the observation space of every frame: its points' bounding box,
    /// with a margin.
    pub log_vol_obs: Vec<Real>,
    /// `log` of the prior of an observation being drawn from each vertex: `−log |V|`.
    pub log_vertex_prior: Vec<Real>,
    /// The welded surface graph (empty unless the history passes run): vertex v's
    /// neighbours are `neighbours[offsets[v]..offsets[v + 1]]`.
    pub offsets: Vec<u32>,
    pub neighbours: Vec<u32>,
    /// Unit vertex normals, area-weighted over the incident triangles (zero for a vertex
    /// on none); empty unless the history passes run.
    pub normals: Vec<Vec3>,
}

/// The vertices welded by position (exactly equal coordinates, as glTF splits them at
/// seams): each vertex's node, and each node's vertices in order, the nodes numbered in
/// order of their first vertex.
pub(crate) fn weld(x: &[Vec3]) -> (Vec<u32>, Vec<Vec<u32>>) {
    let mut index: std::collections::HashMap<[u64; 3], u32> = Default::default();
    let mut members: Vec<Vec<u32>> = Vec::new();
    let node = x
        .iter()
        .enumerate()
        .map(|(v, p)| {
            let key = [p.x.to_bits(), p.y.to_bits(), p.z.to_bits()];
            let m = *index.entry(key).or_insert_with(|| {
                members.push(Vec::new());
                members.len() as u32 - 1
            });
            members[m as usize].push(v as u32);
            m
        })
        .collect();
    (node, members)
}

/// Area-weighted unit vertex normals (zero where a vertex has no area).
fn vertex_normals(x: &[Vec3], triangles: &[[u32; 3]]) -> Vec<Vec3> {
    let mut normals = vec![Vec3::zeros(); x.len()];
    for t in triangles {
        let [a, b, c] = t.map(|i| x[i as usize]);
        let n = (b - a).cross(&(c - a));
        for i in t {
            normals[*i as usize] += n;
        }
    }
    normals
        .into_iter()
        .map(|n| n.try_normalize(Real::EPSILON).unwrap_or_else(Vec3::zeros))
        .collect()
}

/// What a solve runs besides the window's EM and its moves (`docs/algorithm.md` §2.6),
/// resolved from `clusters`. Every solve registers fast-moving parts' starts on each
/// frame's points and ends with the passes over the whole history; `"auto"` also learns
/// the number of parts. (On the accuracy suite's surface capture at the true count, seeds
/// 1–2, the history passes and registered starts took the real models' failure rate from
/// 69 % to 38 % and the creatures' median soft error from 1.15 % to 0.83 %, at twice the
/// time.) The tests switch stages one at a time through [`super::solve_stages`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Stages {
    /// Part slots K.
    pub k: usize,
    /// Parts in use at the start; the other slots are free for the split and birth moves.
    pub initial_parts: usize,
    /// Parts whose motions agree merge, and the final merges and dissolving run.
    pub learn_parts: bool,
    /// Fast-moving parts start each frame registered on its points.
    pub registered_start: bool,
    /// The passes over the whole history after the last frame.
    pub history: bool,
}

impl Stages {
    /// The stages of `params` on a mesh of `vertex_count` (original) vertices.
    pub fn of(params: &SolverParams, vertex_count: usize) -> Self {
        let k = params.clusters.slots(vertex_count);
        let auto = params.clusters.is_auto();
        Self {
            k,
            initial_parts: if auto { AUTO_INITIAL_PARTS.min(k) } else { k },
            learn_parts: auto,
            registered_start: true,
            history: true,
        }
    }
}

impl<'a> Problem<'a> {
    pub fn new(
        x: &'a [Vec3],
        triangles: &[[u32; 3]],
        frames: &'a [Frame],
        params: &'a SolverParams,
        stages: Stages,
    ) -> Self {
        let reference = Aabb::from_points(x);
        let diag = reference.diagonal();
        // NOTE: the outlier densities only have to be finite and fixed. The paper uses one
        // volume for both spaces; measuring the observation space per frame (where the
        // points actually are) makes the uniform outlier density match the data, which
        // lifts outlier recall without costing precision. A margin keeps the volumes
        // positive for flat shapes.
        let margin = 0.05 * diag;
        let log_vol_ref = reference.expanded(margin).volume().ln();
        let log_vol_obs = frames
            .iter()
            .map(|f| Aabb::from_points(&f.points).expanded(margin).volume().ln())
            .collect();
        Self {
            x,
            frames,
            params,
            stages,
            k: stages.k,
            diag,
            log_vol_ref,
            log_vol_obs,
            log_vertex_prior: vec![-(x.len() as Real).ln(); x.len()],
            offsets: Vec::new(),
            neighbours: Vec::new(),
            normals: if stages.history {
                vertex_normals(x, triangles)
            } else {
                Vec::new()
            },
        }
        .with_surface_graph(triangles)
    }

    /// Builds the welded surface graph when the history passes run (their settling of
    /// ambiguous vertices walks it): vertices at the same position
    /// are one node (each copy's neighbours are the union of the copies'), edges come
    /// from the triangles.
    fn with_surface_graph(mut self, triangles: &[[u32; 3]]) -> Self {
        if !self.stages.history {
            return self;
        }
        let n = self.x.len();
        let (node, members) = weld(self.x);
        let mut edges: Vec<(u32, u32)> = Vec::with_capacity(triangles.len() * 6);
        for t in triangles {
            for (a, b) in [(t[0], t[1]), (t[1], t[2]), (t[2], t[0])] {
                let (a, b) = (node[a as usize], node[b as usize]);
                if a != b {
                    edges.push((a, b));
                    edges.push((b, a));
                }
            }
        }
        edges.sort_unstable();
        edges.dedup();
        // Node adjacency, then every vertex gets its node's neighbours' vertices.
        let mut offsets = Vec::with_capacity(n + 1);
        let mut neighbours = Vec::new();
        for v in 0..n {
            offsets.push(neighbours.len() as u32);
            let m = node[v];
            let start = edges.partition_point(|e| e.0 < m);
            for &(_, u) in edges[start..].iter().take_while(|e| e.0 == m) {
                neighbours.extend_from_slice(&members[u as usize]);
            }
        }
        offsets.push(neighbours.len() as u32);
        self.offsets = offsets;
        self.neighbours = neighbours;
        self
    }

    /// σ floor, squared.
    pub fn sigma2_floor(&self) -> Real {
        (self.params.sigma_floor * self.diag).powi(2)
    }

    /// σ reset value σ0, squared.
    pub fn sigma2_reset(&self) -> Real {
        (self.params.sigma_reset * self.diag).powi(2)
    }

    /// Ridge added to every Σ_k.
    pub fn ridge2(&self) -> Real {
        (self.params.covariance_ridge * self.diag).powi(2)
    }
}

/// The model Θ shared by all frames: π, the spatial Gaussians and σ.
#[derive(Debug, Clone)]
pub(crate) struct Model {
    /// `log π_k` (−∞ for a retired part).
    pub log_pi: Vec<Real>,
    /// `N(·; μ_k, Σ_k)`.
    pub gauss: Vec<SpatialGaussian>,
    /// `σ_k²` (all equal when the variance is shared).
    pub sigma2: Vec<Real>,
    /// Parts taken out of the model after their weight collapsed too often.
    pub retired: Vec<bool>,
    /// How many times each part was re-seeded.
    pub reseeds: Vec<u32>,
    /// Per-vertex motion evidence `E_v(k)`, row-major `V × K`, added to `a_v(k)`: how
    /// well part k's finalized transforms carried vertex v onto the observations.
    pub evidence: Vec<Real>,
    /// `D[i·K + j]`: the largest mean squared displacement between part i's and part j's
    /// motions over part j's region in the frames final so far (see
    /// [`super::moves::record_disagreement`]).
    pub disagreement: Vec<Real>,
}

impl Model {
    /// Takes `part` out of use: no prior weight, and its slot free for a split or birth.
    pub fn retire(&mut self, part: usize) {
        self.retired[part] = true;
        self.log_pi[part] = Real::NEG_INFINITY;
    }

    /// The largest σ² of the active parts (0 when none is).
    pub fn largest_sigma2(&self) -> Real {
        (0..self.sigma2.len())
            .filter(|j| !self.retired[*j])
            .map(|j| self.sigma2[j])
            .fold(0.0, Real::max)
    }

    /// Part `j` becomes a copy of `owner` in what the model remembers of the past: `owner`'s
    /// motion evidence and motion disagreements (and none between the two).
    pub fn inherit(&mut self, j: usize, owner: usize) {
        let k = self.log_pi.len();
        for row in self.evidence.chunks_mut(k) {
            row[j] = row[owner];
        }
        let d = &mut self.disagreement;
        for x in 0..k {
            d[j * k + x] = d[owner * k + x];
            d[x * k + j] = d[x * k + owner];
        }
        d[j * k + owner] = 0.0;
        d[owner * k + j] = 0.0;
    }
}

/// A frame of the sliding window: its transforms `T_k^t` and outlier rate `α^t`.
#[derive(Debug, Clone)]
pub(crate) struct WindowFrame {
    /// Index of the frame in the sequence.
    pub index: usize,
    /// Position among the processed frames.
    pub ordinal: usize,
    pub transforms: Vec<RigidTransform>,
    pub alpha: Real,
}
