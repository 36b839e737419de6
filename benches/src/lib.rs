//! invs-benches
