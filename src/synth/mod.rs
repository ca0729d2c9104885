//! Synthetic capture sessions with ground truth.
