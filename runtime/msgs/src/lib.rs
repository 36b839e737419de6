//! invs-msgs
