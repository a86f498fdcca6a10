//! IterNorm: iterative whitening by Newton-Schulz steps (Huang et al., CVPR 2019), the paper's
//! "concept and residual whitening" (Section 4.2, appendix D), over the concatenation of the
//! concept and residual layers.
//!
//! Training (an autodiff device): centre the batch, Sigma = cov + eps I, Sigma_N = Sigma / tr(Sigma),
//! P_0 = I, P_(k+1) = 1.5 P_k - 0.5 P_k^3 Sigma_N for T steps, W = P_T / sqrt(tr(Sigma)), output
//! (x - mean) W, then a learnable per-node affine. The running mean and running whitening matrix
//! (momentum 0.1) are updated from each training batch and used for inference, so that inference
//! on a batch of one gives the same output as inside a larger batch.

use burn::module::{Module, Param, RunningState};
use burn::nn::Initializer;
use burn::tensor::{Device, Tensor};

/// The whitening layer.
#[derive(Module, Debug)]
pub struct IterNorm {
    /// Learnable scale per node.
    pub gamma: Param<Tensor<1>>,
    /// Learnable shift per node.
    pub beta: Param<Tensor<1>>,
    /// Running mean, `[d]`.
    pub running_mean: RunningState<Tensor<1>>,
    /// Running whitening matrix, `[d, d]`.
    pub running_whitening: RunningState<Tensor<2>>,
    /// Newton-Schulz iterations T.
    pub iterations: usize,
    /// Weight of a new batch in the running statistics.
    pub momentum: f64,
    /// Added to the covariance's diagonal.
    pub eps: f64,
}

impl IterNorm {
    /// A layer over `d` nodes.
    pub fn new(d: usize, iterations: usize, momentum: f64, eps: f64, device: &Device) -> Self {
        Self {
            gamma: Initializer::Ones.init([d], device),
            beta: Initializer::Zeros.init([d], device),
            running_mean: RunningState::new(Tensor::zeros([d], device)),
            running_whitening: RunningState::new(Tensor::eye(d, device)),
            iterations,
            momentum,
            eps,
        }
    }

    /// Whitens `x`; batch statistics on an autodiff device (updating the running ones), running
    /// statistics otherwise.
    ///
    /// # Shapes
    /// - x: `[n, d]`
    /// - output: `[n, d]`
    pub fn forward(&self, x: Tensor<2>) -> Tensor<2> {
        let device = x.device();
        let whitened = if device.is_autodiff() {
            let (mean, w) = self.batch_statistics(x.clone());
            let m = self.momentum;
            let rm = self.running_mean.value_sync().to_device(&device);
            let rw = self.running_whitening.value_sync().to_device(&device);
            self.running_mean.update(
                rm.mul_scalar(1.0 - m)
                    .add(mean.clone().squeeze_dim::<1>(0).detach().mul_scalar(m))
                    .detach(),
            );
            self.running_whitening.update(
                rw.mul_scalar(1.0 - m)
                    .add(w.clone().detach().mul_scalar(m))
                    .detach(),
            );
            x.sub(mean).matmul(w)
        } else {
            let mean = self
                .running_mean
                .value()
                .to_device(&device)
                .unsqueeze_dim::<2>(0);
            let w = self.running_whitening.value().to_device(&device);
            x.sub(mean).matmul(w)
        };
        whitened
            .mul(self.gamma.val().unsqueeze_dim::<2>(0))
            .add(self.beta.val().unsqueeze_dim::<2>(0))
    }

    /// Batch mean `[1, d]` and whitening matrix `[d, d]` of `x` `[n, d]`.
    pub fn batch_statistics(&self, x: Tensor<2>) -> (Tensor<2>, Tensor<2>) {
        let device = x.device();
        let [n, d] = x.dims();
        let mean = x.clone().mean_dim(0);
        let centred = x.sub(mean.clone());
        let eye = Tensor::<2>::eye(d, &device);
        let sigma = centred
            .clone()
            .transpose()
            .matmul(centred)
            .div_scalar(n as f64)
            .add(eye.clone().mul_scalar(self.eps));
        let trace = sigma.clone().mul(eye.clone()).sum().reshape([1, 1]);
        let sigma_n = sigma.div(trace.clone());
        let mut p = eye;
        for _ in 0..self.iterations {
            let p3 = p.clone().matmul(p.clone()).matmul(p.clone());
            p = p
                .mul_scalar(1.5)
                .sub(p3.matmul(sigma_n.clone()).mul_scalar(0.5));
        }
        (mean, p.div(trace.sqrt()))
    }
}
