//! End-to-end tests live in `tests/tests/*.rs`; they start the real binaries built by cargo.
