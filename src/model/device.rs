//! The compute device by name: the CPU (burn's flex backend, always built) or, with the `cuda`
//! cargo feature, an NVIDIA GPU through burn's CUDA backend. Everything in `model`, `train` and
//! `restore` takes its device from the caller or from the model, so a GPU is this choice and a
//! feature, not other code. The fused kernel ([`crate::model::fused`]) runs on the CPU only;
//! on a GPU device [`crate::model::fused::Kernel::Auto`] picks burn.

use burn::tensor::Device;

/// The names [`device_by_name`] accepts in this build.
pub fn device_names() -> &'static [&'static str] {
    if cfg!(feature = "cuda") {
        &["cpu", "cuda"]
    } else {
        &["cpu"]
    }
}

/// The device called `name`: `cpu`, or `cuda` / `cuda:N` (GPU N) when built with the `cuda`
/// feature.
pub fn device_by_name(name: &str) -> Result<Device, String> {
    let lower = name.to_ascii_lowercase();
    if lower == "cpu" || lower == "flex" {
        return Ok(Device::flex());
    }
    if let Some(index) = lower.strip_prefix("cuda") {
        let index = match index.strip_prefix(':') {
            Some(n) => n
                .parse::<usize>()
                .map_err(|_| format!("bad GPU index in {name:?}"))?,
            None if index.is_empty() => 0,
            None => return Err(format!("unknown device {name:?}: use cpu or cuda[:N]")),
        };
        return cuda(index);
    }
    Err(format!(
        "unknown device {name:?}: this build knows {}",
        device_names().join(", ")
    ))
}

#[cfg(feature = "cuda")]
fn cuda(index: usize) -> Result<Device, String> {
    Ok(Device::cuda(index))
}

#[cfg(not(feature = "cuda"))]
fn cuda(_index: usize) -> Result<Device, String> {
    Err("this build has no GPU backend: rebuild with `--features cuda`".into())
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
        assert!(device_by_name("cuda:x").unwrap_err().contains("GPU index"));
        if !cfg!(feature = "cuda") {
            assert!(
                device_by_name("cuda")
                    .unwrap_err()
                    .contains("--features cuda")
            );
            assert_eq!(device_names(), ["cpu"]);
        }
    }
}
