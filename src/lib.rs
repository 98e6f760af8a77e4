//! # maskedfusion
//!
//! MaskedFusion (Pereira & Alexandre, ICMLA 2020) 6D object pose estimation from RGB-D frames:
//! segmentation (SegNet) → per-object masks (3×3 median, 5×5 dilation) → masked crops and point
//! clouds → PoseNet (PointNet + PSPNet colour + mask features) → optional DenseFusion refiner.
//!
//! One crate, three builds: wasm (the browser SDK), native library, native CLI. Conventions
//! (units, frames, quaternion order) are those of the design document and are stated on the
//! types that carry them: metres, OpenCV camera frame, `x_cam = R·x_model + t`, quaternions (w, x, y, z).

#[cfg(all(feature = "native", not(target_arch = "wasm32")))]
pub mod alloc;
pub mod bundle;
pub mod camera;
pub mod clock;
#[cfg(all(feature = "native", not(target_arch = "wasm32")))]
pub mod cli;
#[cfg(all(feature = "native", not(target_arch = "wasm32")))]
pub mod data;
pub mod error;
#[cfg(all(feature = "native", not(target_arch = "wasm32")))]
pub mod eval;
pub mod frame;
pub mod icp;
pub mod mesh;
pub mod metrics;
pub mod nn;
pub mod pipeline;
pub mod pose;
pub mod preprocess;
pub mod tensorfile;
#[cfg(all(feature = "native", not(target_arch = "wasm32")))]
pub mod train;
#[cfg(target_arch = "wasm32")]
pub mod web;
pub mod weights;

pub use camera::Intrinsics;
pub use error::{Error, Result};
pub use frame::RgbdFrame;
pub use pose::Pose;
