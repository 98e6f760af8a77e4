//! The neural networks, as backend-agnostic burn modules (the backend is the `Device` the
//! modules and tensors live on), sized by [`NetConfig`].
//!
//! | file | network |
//! |---|---|
//! | [`resnet`] | dilated ResNet-18 backbone (no BN, output stride 8) |
//! | [`psp`] | PSPNet colour CNN → per-pixel log-probability embedding |
//! | [`fusion`] | DenseFusion point/colour fusion (`feat.*`) |
//! | [`posenet`] | DenseFusion / MaskedFusion PoseNet |
//! | [`refiner`] | PoseRefineNet |
//! | [`segnet`] | SegNet semantic segmentation |
//! | [`estimate`] | the reference evaluation's estimate loop (PoseNet + k refiner iterations) |
//! | [`reference`] | the reference quirks (pixel normalisation, mask planes, object-major heads) |
//! | [`ops`] | resampling and pooling with exact PyTorch semantics; `conv2d` (Winograd or burn) |
//! | [`winograd`] | Winograd F(4×4/2×2, 3×3) convolutions for burn-flex inference |
//! | [`direct`] | strided convolutions (im2col + gemm) and max-pooling on the host (burn-flex inference) |
//! | `sgemm` | the SIMD128 gemm under those host convolutions in wasm32 |
//! | [`upconv`] | bilinear upsampling + 3×3 conv computed at the input resolution (burn-flex inference) |

pub mod config;
pub mod direct;
pub mod estimate;
pub mod fusion;
pub mod ops;
pub mod posenet;
pub mod psp;
pub mod reference;
pub mod refiner;
pub mod resnet;
pub mod segnet;
// Off wasm32 only its tests use it.
#[cfg_attr(not(all(target_arch = "wasm32", target_feature = "simd128")), allow(dead_code))]
mod sgemm;
pub mod upconv;
pub mod winograd;

pub use config::{CnnConfig, MaskEncoder, NetConfig, PoseNetConfig, RefinerConfig, SegNetConfig};
pub use estimate::{
    Estimate, EstimateInput, PoseVote, QuatPose, RefineStep, Refinement, estimate, estimate_async, estimate_async_with, estimate_with,
    image_tensor,
};
pub use posenet::{PoseNet, PoseNetOutput};
pub use refiner::{PoseRefineNet, RefinerOutput};
pub use segnet::SegNet;
