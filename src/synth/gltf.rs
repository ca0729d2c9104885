//! A synthetic sequence from a real skinned, animated glTF: the model posed by its own skin
//! and one of its clips (see [`crate::io::pose`]).

use crate::geometry::{Mesh, Real, Vec3};
use crate::io::pose::SkinnedModel;
use crate::synth::{SynthOptions, SynthSequence, assemble_posed};

/// Samples clip `clip` of `model` at `fps` frames per second, from the clip's first key to
/// its last (frame `i` at `start + i / fps`, stored with time `i / fps`), and observes
/// every pose with `opts`.
///
/// The reference mesh is the first sampled pose (not the bind pose: the data's clips start
/// up to 40 % of the diagonal away from it). The true part of a vertex is its dominant
/// node ([`SkinnedModel::dominant_nodes`]), numbered by increasing node index and named
/// after the node; `truth.transforms` holds each such node's rigid motion from the first
/// pose. A blended vertex does not follow any one part exactly: the truth to score
/// against is `truth.positions`, the skinned vertices.
///
/// # Panics
///
/// If `clip` is not a clip of the model, or `fps` is not positive.
pub fn from_gltf(
    model: &SkinnedModel,
    clip: usize,
    fps: Real,
    opts: &SynthOptions,
) -> SynthSequence {
    assert!(fps > 0.0, "fps must be positive");
    let c = &model.clips()[clip];
    let frames = ((c.end - c.start) * fps + 1e-9).floor() as usize + 1;
    let times: Vec<Real> = (0..frames).map(|i| c.start + i as Real / fps).collect();
    let positions: Vec<_> = times.iter().map(|&t| model.pose(clip, t)).collect();

    let dominant = model.dominant_nodes();
    let mut nodes: Vec<usize> = dominant.iter().flatten().map(|&(n, _)| n).collect();
    nodes.sort_unstable();
    nodes.dedup();
    let labels: Vec<usize> = dominant
        .iter()
        .map(|d| d.map_or(0, |(n, _)| nodes.binary_search(&n).unwrap_or(0)))
        .collect();
    let part_names = nodes.iter().map(|&n| model.node_name(n)).collect();
    let transforms = times
        .iter()
        .map(|&t| model.node_motions(clip, &nodes, times[0], t))
        .collect();
    let mesh = Mesh {
        vertices: positions[0].clone(),
        triangles: model.triangles().to_vec(),
    };
    let name = match &c.name {
        Some(name) => format!("gltf:{name}"),
        None => format!("gltf:#{clip}"),
    };
    assemble_posed(
        &name,
        mesh,
        part_names,
        labels,
        transforms,
        positions,
        fps,
        // glTF is Y-up.
        Vec3::y(),
        opts,
    )
}
