//! Where a run computes: the `--device` spelling, its wire form, and the burn device.
//!
//! `cpu` is burn's flex backend (rayon threads, SIMD kernels), always built. With the `gpu`
//! cargo feature, `cuda:N` and `gpu:N` select the N-th discrete GPU through burn's wgpu backend
//! on Vulkan (burn's native CUDA backend needs an LLVM download at build time, which cluster
//! build machines without internet cannot do; Vulkan drives the same NVIDIA GPUs).

use burn::tensor::Device;

/// A compute device as the command line and the wire name it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ComputeDevice {
    /// The CPU (flex backend).
    Cpu,
    /// GPU `N` (wgpu on Vulkan); `cuda:N` on the command line means the same GPU.
    Gpu(u32),
}

impl ComputeDevice {
    /// Parses `cpu`, `cuda:N` or `gpu:N`.
    pub fn parse(text: &str) -> Result<ComputeDevice, String> {
        let index = |rest: &str| {
            rest.parse::<u32>().map_err(|_| format!("device {text:?}: {rest:?} is not a GPU index"))
        };
        match text {
            "cpu" => Ok(ComputeDevice::Cpu),
            t if t.starts_with("cuda:") => Ok(ComputeDevice::Gpu(index(&t[5..])?)),
            t if t.starts_with("gpu:") => Ok(ComputeDevice::Gpu(index(&t[4..])?)),
            _ => Err(format!("device {text:?}: expected cpu, cuda:N or gpu:N")),
        }
    }

    /// True when this build can run on it.
    pub fn is_built(self) -> bool {
        matches!(self, ComputeDevice::Cpu) || cfg!(feature = "gpu")
    }

    /// The wire form, for capability matching.
    pub fn to_wire(self) -> protocol::Device {
        match self {
            ComputeDevice::Cpu => protocol::Device::Cpu,
            ComputeDevice::Gpu(n) => protocol::Device::Wgpu(n),
        }
    }

    /// The burn device (not differentiable; training adds autodiff itself).
    pub fn burn(self) -> Result<Device, String> {
        match self {
            ComputeDevice::Cpu => Ok(Device::flex()),
            #[cfg(feature = "gpu")]
            ComputeDevice::Gpu(n) => {
                Ok(Device::vulkan(burn::tensor::DeviceKind::DiscreteGpu(n as usize)))
            }
            #[cfg(not(feature = "gpu"))]
            ComputeDevice::Gpu(n) => Err(format!(
                "gpu:{n}: this binary was built without GPU support; rebuild with \
                 `cargo build --release --features gpu`"
            )),
        }
    }
}

impl std::fmt::Display for ComputeDevice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ComputeDevice::Cpu => write!(f, "cpu"),
            ComputeDevice::Gpu(n) => write!(f, "gpu:{n}"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_three_spellings_and_names_bad_ones() {
        assert_eq!(ComputeDevice::parse("cpu"), Ok(ComputeDevice::Cpu));
        assert_eq!(ComputeDevice::parse("cuda:1"), Ok(ComputeDevice::Gpu(1)));
        assert_eq!(ComputeDevice::parse("gpu:0"), Ok(ComputeDevice::Gpu(0)));
        assert!(ComputeDevice::parse("cuda:x").unwrap_err().contains("not a GPU index"));
        assert!(ComputeDevice::parse("tpu").unwrap_err().contains("expected cpu, cuda:N or gpu:N"));
        assert_eq!(ComputeDevice::Gpu(2).to_string(), "gpu:2");
        assert!(ComputeDevice::Cpu.burn().is_ok());
        if !cfg!(feature = "gpu") {
            assert!(ComputeDevice::Gpu(0).burn().unwrap_err().contains("--features gpu"));
        }
    }
}
