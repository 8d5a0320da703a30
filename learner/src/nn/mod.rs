//! Dense neural-network numerics on faer: layers, MLPs, activations, orthogonal init, Adam,
//! gradient clipping, the shared training loop and safetensors I/O. faer is used only inside
//! this module.
//!
//! Storage conventions (shared with the wire format, docs/design.md §4):
//! - activations are f32, batch-major, row-major `(batch, features)`;
//! - a layer's weight is row-major `(out_dim, in_dim)` and its bias is `(out_dim)`;
//!   the layer computes `y = act(x · Wᵀ + b)`.

pub mod activation;
pub mod adam;
pub mod clip;
mod gemm;
pub mod init;
pub mod io;
pub mod mlp;
pub mod trainer;

pub use activation::{tanh_fast, Activation};
pub use adam::{Adam, AdamConfig, AdamMoments};
pub use clip::{clip_grad_norm, global_norm};
pub use gemm::{set_zeroupper, zeroupper_enabled};
pub use init::orthogonal;
pub use io::{load_tensors, save_tensors, NamedTensor, TensorIoError};
pub use mlp::{LayerView, Mlp, MlpError, MlpWork};
pub use trainer::{gather, Flow, Minibatches, Optimizer, Skipped, Tensor};
