//! Detection (in progress).
