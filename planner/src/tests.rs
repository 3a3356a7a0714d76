//! Tests over the demo food court: coverage, doses, free-floor moves, split, determinism.
