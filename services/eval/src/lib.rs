//! invs-eval
