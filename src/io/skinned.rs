//! The skinned, animated GLB of a solver result, and a plain mesh GLB.
