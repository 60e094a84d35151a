//! End-to-end tests of pushq-profile (being written).
