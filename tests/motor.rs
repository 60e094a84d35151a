//! End-to-end tests of pushq-motor (being written).
