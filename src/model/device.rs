//! The compute device by name: the CPU (burn's flex backend, always built) or, with the `wgpu`
//! cargo feature, a GPU through burn's wgpu backend (Vulkan, Metal or DirectX, whichever the
//! machine offers). Everything in `model`, `train` and `restore` takes its device from the
//! caller or from the model, so a GPU is this choice and a feature, not other code. The fused
//! kernel ([`crate::model::fused`]) runs on the CPU only; on a GPU device
//! [`crate::model::fused::Kernel::Auto`] picks burn.
//!
//! Why wgpu and not CUDA: burn 0.22's CUDA backend builds CubeCL's LLVM bundle, whose build
//! script downloads LLVM, which an offline build (ours, CI's) cannot do.

use burn::tensor::Device;

/// The names [`device_by_name`] accepts in this build.
pub fn device_names() -> &'static [&'static str] {
    if cfg!(feature = "wgpu") {
        &["cpu", "gpu", "gpu:N"]
    } else {
        &["cpu"]
    }
}

/// The device called `name`: `cpu`, or `gpu` (wgpu's preferred adapter) / `gpu:N` (discrete
/// GPU N) when built with the `wgpu` feature.
pub fn device_by_name(name: &str) -> Result<Device, String> {
    let lower = name.to_ascii_lowercase();
    if lower == "cpu" || lower == "flex" {
        return Ok(Device::flex());
    }
    if let Some(rest) = lower.strip_prefix("gpu") {
        let index = match rest.strip_prefix(':') {
            Some(n) => Some(
                n.parse::<usize>()
                    .map_err(|_| format!("bad GPU index in {name:?}"))?,
            ),
            None if rest.is_empty() => None,
            None => return Err(format!("unknown device {name:?}: use cpu, gpu or gpu:N")),
        };
        return gpu(index);
    }
    Err(format!(
        "unknown device {name:?}: this build knows {}",
        device_names().join(", ")
    ))
}

#[cfg(feature = "wgpu")]
fn gpu(index: Option<usize>) -> Result<Device, String> {
    use burn::tensor::DeviceKind;
    Ok(Device::wgpu(match index {
        Some(index) => DeviceKind::DiscreteGpu(index),
        None => DeviceKind::DefaultDevice,
    }))
}

#[cfg(not(feature = "wgpu"))]
fn gpu(_index: Option<usize>) -> Result<Device, String> {
    Err("this build has no GPU backend: rebuild with `--features wgpu`".into())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_map_to_devices_or_clear_errors() {
        assert_eq!(device_by_name("cpu").unwrap(), Device::flex());
        assert_eq!(device_by_name("CPU").unwrap(), Device::flex());
        assert!(
            device_by_name("tpu")
                .unwrap_err()
                .contains("unknown device")
        );
        assert!(device_by_name("gpu:x").unwrap_err().contains("GPU index"));
        if !cfg!(feature = "wgpu") {
            assert!(
                device_by_name("gpu")
                    .unwrap_err()
                    .contains("--features wgpu")
            );
            assert_eq!(device_names(), ["cpu"]);
        }
    }
}
