//! The compute device: burn's `flex` CPU backend by default; burn's wgpu backend (any GPU, or
//! software Vulkan) when the crate is built with the `gpu` feature.

use burn::tensor::Device;

/// Names accepted by [`by_name`].
pub const DEVICES: &str = if cfg!(feature = "gpu") {
    "cpu, gpu"
} else {
    "cpu (build with --features gpu for gpu)"
};

/// The CPU device.
pub fn cpu() -> Device {
    Device::flex()
}

/// A device by name: `cpu`, or `gpu` when built with the `gpu` feature.
pub fn by_name(name: &str) -> Result<Device, String> {
    match name {
        "cpu" => Ok(cpu()),
        #[cfg(feature = "gpu")]
        "gpu" => Ok(Device::wgpu(Default::default())),
        other => Err(format!("unknown device `{other}` (available: {DEVICES})")),
    }
}

/// Whether `device` (autodiff or not) is the CPU backend.
pub fn is_cpu(device: &Device) -> bool {
    device.clone().inner() == cpu()
}
