//! invs-tests
