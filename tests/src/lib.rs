//! Cross-crate tests live in `tests/*.rs`; fixtures in `golden/`.
