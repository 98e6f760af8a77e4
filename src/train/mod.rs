//! Training (native): DenseFusion's losses and the training loops of the networks.

pub mod examples;
pub mod loss;
pub mod plot;
pub mod pose;
pub mod refine;
pub mod seg;
