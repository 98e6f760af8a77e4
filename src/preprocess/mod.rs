//! Pre-processing between segmentation and PoseNet, in plain Rust: mask clean-up (the paper's
//! 3×3 median + 5×5 dilation), the reference box helpers, the masked crop, `choose` sampling and
//! back-projection to point clouds; the surface normals an RGB-D SegNet takes.

pub mod bbox;
pub mod blobs;
pub mod cloud;
pub mod crop;
pub mod grow;
pub mod mask;
pub mod normals;

pub use bbox::{BBox, linemod_bbox, linemod_mask_to_bbox, ycb_bbox};
pub use blobs::{blob_extent, depth_blobs};
pub use cloud::{DepthConvention, backproject, depth_gate};
pub use crop::{ObjectCrop, choose_pixels, crop_object, map_choose, resample_crop};
pub use mask::{Mask, dilate_2x1_callss, dilate_5x5, largest_component, median_3x3, postprocess};
