//! How results are judged against ground truth.
