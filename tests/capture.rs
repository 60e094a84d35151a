//! End-to-end tests of pushq-capture (being written).
