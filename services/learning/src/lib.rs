//! Federated averaging and knowledge distillation (paper Alg. 2 and 3).

pub mod config;
