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

/// Whether `device` (autodiff or not) is the CPU backend.
pub fn is_cpu(device: &Device) -> bool {
    device.clone().inner() == cpu()
}

/// A device by name: `cpu`, or `gpu` when built with the `gpu` feature. `gpu` is probed with a
/// small computation first, so that a machine without a usable adapter gets an error here rather
/// than a panic in the middle of a run.
pub fn by_name(name: &str) -> Result<Device, String> {
    match name {
        "cpu" => Ok(cpu()),
        #[cfg(feature = "gpu")]
        "gpu" => gpu(),
        other => Err(format!("unknown device `{other}` (available: {DEVICES})")),
    }
}

/// wgpu's default adapter (the most powerful GPU, or Mesa's software Vulkan), checked by a probe.
#[cfg(feature = "gpu")]
pub fn gpu() -> Result<Device, String> {
    use burn::tensor::Tensor;
    let device = Device::wgpu(Default::default());
    let probe = device.clone();
    // wgpu panics where it finds no adapter; keep its message out of the user's way.
    let hook = std::panic::take_hook();
    std::panic::set_hook(Box::new(|_| {}));
    let result = std::panic::catch_unwind(move || {
        Tensor::<1>::from_floats([1.0f32, 2.0], &probe)
            .sum()
            .into_scalar::<f32>()
    });
    std::panic::set_hook(hook);
    match result {
        Ok(sum) if sum == 3.0 => Ok(device),
        Ok(sum) => Err(format!(
            "device gpu: the adapter answered a probe (1 + 2) with {sum}; use --device cpu"
        )),
        Err(payload) => {
            let why = payload
                .downcast_ref::<String>()
                .map(String::as_str)
                .or_else(|| payload.downcast_ref::<&str>().copied())
                .unwrap_or("no reason given");
            Err(format!(
                "device gpu: no usable wgpu adapter ({why}); install a GPU driver, or Mesa's \
                 software Vulkan (Debian: mesa-vulkan-drivers), or use --device cpu"
            ))
        }
    }
}
