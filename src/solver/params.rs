//! Solver parameters, their defaults and their validation.
//!
//! Defaults come from the paper (§5–§6) where it gives one, and otherwise from the
//! measurements in `docs/algorithm.md` ("Measured on a prototype").

use serde::{Deserialize, Serialize};

use super::SolverError;
use crate::geometry::Real;

/// How the sparse γ-tables are filled (paper §5.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default, utoipa::ToSchema)]
#[serde(rename_all = "snake_case")]
pub enum CandidateSearch {
    /// k-nearest-neighbour queries in a k-d tree of moved vertices `R_k X_v + t_k`,
    /// rebuilt once per iteration and frame (the paper's method).
    #[default]
    KdTree,
    /// Every (part, vertex) pair for every observation: exact, `O(K·|V|)` per
    /// observation. For tests and small problems only.
    Dense,
}

/// How many rigid parts: a fixed count, or learnt from the motion.
///
/// In JSON a positive integer or the word `"auto"`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Clusters {
    /// K part slots, all in use from the start (paper §6: K an over-estimate). The passes
    /// over the history may still leave a slot unused where a part is absorbed.
    Count(usize),
    /// Learn the number: up to [`AUTO_CLUSTERS`] slots (at most one per vertex),
    /// [`AUTO_INITIAL_PARTS`] in use at the start, parts whose motions agree merged online
    /// and over the whole history (`docs/algorithm.md` §3.11). The default: on the
    /// accuracy suite's surface capture it tracks the real models better than their true
    /// count does (failure rate 25 % against 38 %).
    #[default]
    Auto,
}

impl Clusters {
    /// The part slots of a solve on a mesh of `vertex_count` vertices.
    pub fn slots(self, vertex_count: usize) -> usize {
        match self {
            Self::Count(k) => k,
            Self::Auto => AUTO_CLUSTERS.min(vertex_count.max(1)),
        }
    }

    /// Whether the number of parts is learnt.
    pub fn is_auto(self) -> bool {
        self == Self::Auto
    }
}

impl Serialize for Clusters {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        match self {
            Self::Count(k) => s.serialize_u64(*k as u64),
            Self::Auto => s.serialize_str("auto"),
        }
    }
}

impl<'de> Deserialize<'de> for Clusters {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
        struct Visitor;
        impl serde::de::Visitor<'_> for Visitor {
            type Value = Clusters;
            fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
                f.write_str("a positive number of parts or \"auto\"")
            }
            fn visit_u64<E: serde::de::Error>(self, v: u64) -> Result<Clusters, E> {
                usize::try_from(v)
                    .map(Clusters::Count)
                    .map_err(|_| E::custom(format!("{v} parts is too many")))
            }
            fn visit_i64<E: serde::de::Error>(self, v: i64) -> Result<Clusters, E> {
                u64::try_from(v)
                    .map_err(|_| E::custom(format!("a number of parts is positive, got {v}")))
                    .and_then(|v| self.visit_u64(v))
            }
            fn visit_str<E: serde::de::Error>(self, v: &str) -> Result<Clusters, E> {
                if v == "auto" {
                    Ok(Clusters::Auto)
                } else {
                    Err(E::custom(format!(
                        "expected a number of parts or \"auto\", got \"{v}\""
                    )))
                }
            }
        }
        d.deserialize_any(Visitor)
    }
}

impl utoipa::PartialSchema for Clusters {
    fn schema() -> utoipa::openapi::RefOr<utoipa::openapi::schema::Schema> {
        use utoipa::openapi::schema::{ObjectBuilder, OneOfBuilder, Type};
        OneOfBuilder::new()
            .item(
                ObjectBuilder::new()
                    .schema_type(Type::Integer)
                    .minimum(Some(1))
                    .description(Some("K parts from the start")),
            )
            .item(
                ObjectBuilder::new()
                    .schema_type(Type::String)
                    .enum_values(Some(["auto"]))
                    .description(Some("Learn the number of parts")),
            )
            .description(Some(
                "Parts K, or `\"auto\"` (the default): learn the number, up to 24 parts \
                 (or the vertex count), 6 in use at the start",
            ))
            .into()
    }
}

impl utoipa::ToSchema for Clusters {}

/// The solver's parameters ([`SolverParams::default`] gives every default).
///
/// In JSON every field is optional (a missing one takes its default) and an unknown one
/// is an error. The stages each parameter belongs to are in `docs/algorithm.md`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, utoipa::ToSchema)]
#[serde(default, deny_unknown_fields)]
pub struct SolverParams {
    /// Parts K, or `"auto"` (the default): learn the number of parts.
    pub clusters: Clusters,
    /// Sliding window W in processed frames (paper §5.2). Default 2, the paper's for real
    /// sequences; W = 1 is 2–3× cheaper.
    #[schema(minimum = 1)]
    pub window: usize,
    /// Process every n-th frame (paper §6.2 keeps real observations 5 frames apart).
    /// Default 1: every frame.
    #[schema(minimum = 1)]
    pub frame_step: usize,
    /// Pairs `(k, v)` kept per observation in its sparse table (paper §5.1: 5–10).
    /// Default 10, at most 64.
    #[schema(minimum = 1, maximum = 64)]
    pub neighbors: usize,
    /// Pairs fetched from the k-d tree per observation before rescoring with the full
    /// score and keeping the best `neighbors`: fetching more repairs lists crowded by
    /// near-identical moved positions. Default 20, between `neighbors` and 256.
    #[schema(minimum = 1, maximum = 256)]
    pub fetch: usize,
    /// EM iterations per frame entering the window, at most. Default 50.
    #[schema(minimum = 1)]
    pub max_iterations: usize,
    /// Relative change of the log-likelihood between two iterations that ends a frame's
    /// EM. Default 1e-4 (re-selected candidates make the likelihood jitter below it).
    #[schema(value_type = f64, minimum = 0)]
    pub tolerance: Real,
    /// Seed of every random choice (k-means++ start, re-seeding). Default 0.
    pub seed: u64,
    /// Whole solves run, each from its own seed (the first from `seed`); the one with the
    /// least mean rms plus roughness of the deformed mesh is kept, and the result lists
    /// them all. Default 1; each costs a whole solve.
    #[schema(minimum = 1, maximum = 8)]
    pub restarts: usize,
    /// The observation model: the longest edge of the mesh the mixture is made of, as a
    /// fraction of the bounding-box diagonal. Longer triangles are cut in two at their
    /// longest edge's middle until none is longer; each new point is a fixed mix of its
    /// triangle's corners and moves with them, so a point sampled anywhere on the surface
    /// finds the mixture within about the noise. Results are the original vertices'.
    /// 0 keeps the paper's model (every point a noisy copy of a vertex), which is what
    /// points taken at the vertices want. Default 0.025 (`docs/algorithm.md` §2.2a).
    #[schema(value_type = f64, minimum = 0, maximum = 1)]
    pub surface_spacing: Real,
    /// One σ shared by all parts (paper §6: "best and more stable"); `false` gives every
    /// part its own. Default `true`.
    pub shared_variance: bool,
    /// Outlier rate α a frame starts from when it enters the window, in (0, 1).
    /// Default 0.1.
    #[schema(value_type = f64, exclusive_minimum = 0, exclusive_maximum = 1)]
    pub outlier_rate: Real,
    /// σ is raised to at least this fraction of the diagonal when a frame enters the
    /// window, so that the next frame's motion is not hundreds of a collapsed σ away.
    /// Default 0.05.
    #[schema(value_type = f64, exclusive_minimum = 0, exclusive_maximum = 1)]
    pub sigma_reset: Real,
    /// Floor of σ, fraction of the diagonal (at most `sigma_reset`). Default 1e-4.
    #[schema(value_type = f64, exclusive_minimum = 0, exclusive_maximum = 1)]
    pub sigma_floor: Real,
    /// A pair `(k, v)` is indexed for the search only when `β_v(k)` reaches this (a
    /// vertex's most likely part always is): pairs the spatial prior rules out crowd
    /// useful neighbours out of short lists. Default 1e-3.
    #[schema(value_type = f64, minimum = 0, exclusive_maximum = 1)]
    pub beta_threshold: Real,
    /// A part whose share of a frame's observations falls below this fraction of its
    /// share of β follows the motion observed on its own region instead of its starved
    /// fit. Default 0.25; 0 disables the rule.
    #[schema(value_type = f64, minimum = 0, maximum = 1)]
    pub starving_ratio: Real,
    /// Ridge added to every part's covariance Σ_k, fraction of the diagonal (squared).
    /// Default 1e-3.
    #[schema(value_type = f64, exclusive_minimum = 0, exclusive_maximum = 1)]
    pub covariance_ridge: Real,
    /// Deterministic annealing on frame entry: in the EM of a frame that just entered, σ
    /// may not fall below `σ0 · sigma_annealing^(i+1)` at iteration i, so the motions
    /// settle at a coarse scale before the matches sharpen. Default 0.7 (about twice the
    /// iterations per frame); 0 disables it.
    #[schema(value_type = f64, minimum = 0, exclusive_maximum = 1)]
    pub sigma_annealing: Real,
    /// How the sparse tables are filled: `kd_tree` (the paper's, default) or `dense`
    /// (every pair; exact, for tests and small problems).
    pub search: CandidateSearch,
    /// Weight λ of the per-vertex motion evidence in the segmentation: each frame that
    /// leaves the window counts, against part k of vertex v, how far k carries v from the
    /// observations matched to v, so β follows the motion each vertex was seen to make and
    /// not only the spatial Gaussians. Default 3; 0 is the paper's model.
    #[schema(value_type = f64, minimum = 0)]
    pub motion_evidence: Real,
    /// Distance scale of the motion evidence, fraction of the diagonal (the model's σ when
    /// that is larger). Default 0.05 (σ0).
    #[schema(value_type = f64, exclusive_minimum = 0, maximum = 1)]
    pub evidence_scale: Real,
    /// Split moves after each frame's EM (`moves.rs`): a part whose RMS residual over the
    /// window (off the surface, along the normals) exceeds this multiple of the median
    /// part's, and that two rigid motions explain far better than one, is split into a
    /// free slot. Default 1.5: on the suite's surface captures a part two limbs share
    /// stands 1.2–2 times above the median, never 3; 0 disables the moves.
    #[schema(value_type = f64, minimum = 0)]
    pub split_ratio: Real,
    /// Two parts whose motions never carried a region further apart than this fraction of
    /// the diagonal may merge to free a slot for a split. Default 0.05.
    #[schema(value_type = f64, minimum = 0)]
    pub merge_distance: Real,
}

impl Default for SolverParams {
    fn default() -> Self {
        Self {
            clusters: Clusters::Auto,
            window: 2,
            frame_step: 1,
            neighbors: 10,
            fetch: 20,
            max_iterations: 50,
            tolerance: 1e-4,
            seed: 0,
            restarts: 1,
            surface_spacing: 0.025,
            shared_variance: true,
            outlier_rate: 0.1,
            sigma_reset: 0.05,
            sigma_floor: 1e-4,
            beta_threshold: 1e-3,
            starving_ratio: 0.25,
            covariance_ridge: 1e-3,
            sigma_annealing: 0.7,
            search: CandidateSearch::KdTree,
            motion_evidence: 3.0,
            evidence_scale: 0.05,
            split_ratio: 1.5,
            merge_distance: 0.05,
        }
    }
}

/// The most part slots of `"clusters": "auto"`.
pub const AUTO_CLUSTERS: usize = 24;
/// The parts in use at the start with `"clusters": "auto"`: the cylinder tracks with up to
/// 6 from the start and fails with 8 or more.
pub const AUTO_INITIAL_PARTS: usize = 6;

/// The largest `restarts` accepted.
pub const MAX_RESTARTS: usize = 8;
/// The largest `neighbors` accepted.
pub const MAX_NEIGHBORS: usize = 64;
/// The largest `fetch` accepted.
pub const MAX_FETCH: usize = 256;

impl SolverParams {
    /// Checks every field against its range for a mesh of `vertex_count` vertices.
    ///
    /// # Errors
    /// [`SolverError::InvalidParameter`] naming the first offending field.
    pub fn validate(&self, vertex_count: usize) -> Result<(), SolverError> {
        fn bad(field: &'static str, message: String) -> Result<(), SolverError> {
            Err(SolverError::InvalidParameter { field, message })
        }
        if let Clusters::Count(k) = self.clusters {
            if k < 1 || k > vertex_count {
                return bad(
                    "clusters",
                    format!(
                        "must be between 1 and the vertex count ({vertex_count}), or \"auto\", got {k}"
                    ),
                );
            }
            if k > u16::MAX as usize {
                return bad("clusters", format!("must be at most {}", u16::MAX));
            }
        }
        if !(0.0..=1.0).contains(&self.surface_spacing) {
            return bad(
                "surface_spacing",
                format!("must be between 0 and 1, got {}", self.surface_spacing),
            );
        }
        if !(1..=MAX_RESTARTS).contains(&self.restarts) {
            return bad(
                "restarts",
                format!(
                    "must be between 1 and {MAX_RESTARTS}, got {}",
                    self.restarts
                ),
            );
        }
        if self.window < 1 {
            return bad("window", "must be at least 1".into());
        }
        if self.frame_step < 1 {
            return bad("frame_step", "must be at least 1".into());
        }
        if !(1..=MAX_NEIGHBORS).contains(&self.neighbors) {
            return bad(
                "neighbors",
                format!(
                    "must be between 1 and {MAX_NEIGHBORS}, got {}",
                    self.neighbors
                ),
            );
        }
        if self.fetch < self.neighbors || self.fetch > MAX_FETCH {
            return bad(
                "fetch",
                format!(
                    "must be between neighbors ({}) and {MAX_FETCH}, got {}",
                    self.neighbors, self.fetch
                ),
            );
        }
        if self.max_iterations < 1 {
            return bad("max_iterations", "must be at least 1".into());
        }
        if !(self.tolerance.is_finite() && self.tolerance >= 0.0) {
            return bad(
                "tolerance",
                format!("must be finite and non-negative, got {}", self.tolerance),
            );
        }
        if !(self.outlier_rate > 0.0 && self.outlier_rate < 1.0) {
            return bad(
                "outlier_rate",
                format!(
                    "must be strictly between 0 and 1, got {}",
                    self.outlier_rate
                ),
            );
        }
        for (field, value) in [
            ("sigma_reset", self.sigma_reset),
            ("sigma_floor", self.sigma_floor),
            ("covariance_ridge", self.covariance_ridge),
        ] {
            if !(value.is_finite() && value > 0.0 && value < 1.0) {
                return bad(
                    field,
                    format!(
                        "must be strictly between 0 and 1 (a fraction of the diagonal), got {value}"
                    ),
                );
            }
        }
        if self.sigma_floor > self.sigma_reset {
            return bad(
                "sigma_floor",
                format!(
                    "must not exceed sigma_reset ({}), got {}",
                    self.sigma_reset, self.sigma_floor
                ),
            );
        }
        if !(self.beta_threshold.is_finite() && (0.0..1.0).contains(&self.beta_threshold)) {
            return bad(
                "beta_threshold",
                format!("must be in [0, 1), got {}", self.beta_threshold),
            );
        }
        if !(self.starving_ratio.is_finite() && (0.0..=1.0).contains(&self.starving_ratio)) {
            return bad(
                "starving_ratio",
                format!("must be in [0, 1], got {}", self.starving_ratio),
            );
        }
        if !(self.sigma_annealing.is_finite() && (0.0..1.0).contains(&self.sigma_annealing)) {
            return bad(
                "sigma_annealing",
                format!("must be in [0, 1), got {}", self.sigma_annealing),
            );
        }
        if !(self.motion_evidence.is_finite() && self.motion_evidence >= 0.0) {
            return bad(
                "motion_evidence",
                format!("must be finite and ≥ 0, got {}", self.motion_evidence),
            );
        }
        if !(self.split_ratio.is_finite() && (self.split_ratio == 0.0 || self.split_ratio > 1.0)) {
            return bad(
                "split_ratio",
                format!("must be 0 (off) or above 1, got {}", self.split_ratio),
            );
        }
        if !(self.evidence_scale > 0.0 && self.evidence_scale <= 1.0) {
            return bad(
                "evidence_scale",
                format!("must be in (0, 1], got {}", self.evidence_scale),
            );
        }
        if !(self.merge_distance.is_finite() && self.merge_distance >= 0.0) {
            return bad(
                "merge_distance",
                format!("must be finite and ≥ 0, got {}", self.merge_distance),
            );
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn field_of(p: &SolverParams, v: usize) -> Option<&'static str> {
        match p.validate(v) {
            Err(SolverError::InvalidParameter { field, .. }) => Some(field),
            _ => None,
        }
    }

    #[test]
    fn defaults_are_valid() {
        assert_eq!(field_of(&SolverParams::default(), 100), None);
    }

    #[test]
    fn each_error_names_its_field() {
        let d = SolverParams::default;
        let cases: Vec<(SolverParams, &str)> = vec![
            (
                SolverParams {
                    clusters: Clusters::Count(0),
                    ..d()
                },
                "clusters",
            ),
            (
                SolverParams {
                    clusters: Clusters::Count(101),
                    ..d()
                },
                "clusters",
            ),
            (SolverParams { window: 0, ..d() }, "window"),
            (
                SolverParams {
                    frame_step: 0,
                    ..d()
                },
                "frame_step",
            ),
            (
                SolverParams {
                    neighbors: 0,
                    ..d()
                },
                "neighbors",
            ),
            (
                SolverParams {
                    neighbors: 65,
                    fetch: 100,
                    ..d()
                },
                "neighbors",
            ),
            (SolverParams { fetch: 5, ..d() }, "fetch"),
            (
                SolverParams {
                    max_iterations: 0,
                    ..d()
                },
                "max_iterations",
            ),
            (
                SolverParams {
                    tolerance: Real::NAN,
                    ..d()
                },
                "tolerance",
            ),
            (
                SolverParams {
                    outlier_rate: 0.0,
                    ..d()
                },
                "outlier_rate",
            ),
            (
                SolverParams {
                    outlier_rate: 1.0,
                    ..d()
                },
                "outlier_rate",
            ),
            (
                SolverParams {
                    sigma_reset: -1.0,
                    ..d()
                },
                "sigma_reset",
            ),
            (
                SolverParams {
                    sigma_floor: 0.5,
                    ..d()
                },
                "sigma_floor",
            ),
            (
                SolverParams {
                    beta_threshold: 1.0,
                    ..d()
                },
                "beta_threshold",
            ),
            (
                SolverParams {
                    starving_ratio: 2.0,
                    ..d()
                },
                "starving_ratio",
            ),
        ];
        for (p, field) in cases {
            assert_eq!(field_of(&p, 100), Some(field), "{p:?}");
        }
    }

    #[test]
    fn clusters_is_a_count_or_auto() {
        let p: SolverParams = serde_json::from_value(serde_json::json!({"seed": 3})).unwrap();
        assert_eq!(p.clusters, Clusters::Auto, "auto is the default");
        for (json, clusters) in [
            (serde_json::json!(7), Clusters::Count(7)),
            (serde_json::json!("auto"), Clusters::Auto),
        ] {
            let p: SolverParams =
                serde_json::from_value(serde_json::json!({ "clusters": json })).unwrap();
            assert_eq!(p.clusters, clusters);
        }
        let back = serde_json::to_value(SolverParams::default()).unwrap();
        assert_eq!(back["clusters"], "auto");
        let back = serde_json::to_value(SolverParams {
            clusters: Clusters::Count(4),
            ..SolverParams::default()
        })
        .unwrap();
        assert_eq!(back["clusters"], 4);
        for bad in [
            serde_json::json!("many"),
            serde_json::json!("7"),
            serde_json::json!(-1),
            serde_json::json!(2.5),
            serde_json::json!(null),
        ] {
            let err =
                serde_json::from_value::<SolverParams>(serde_json::json!({ "clusters": bad }))
                    .unwrap_err()
                    .to_string();
            assert!(err.contains("auto") || err.contains("positive"), "{err}");
        }
        assert_eq!(Clusters::Auto.slots(10), 10);
        assert_eq!(Clusters::Auto.slots(1000), AUTO_CLUSTERS);
        assert_eq!(Clusters::Count(3).slots(1000), 3);
    }
}
