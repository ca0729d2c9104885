//! The EM solver.
