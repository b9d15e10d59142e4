//! Where a run computes: the `--device` spelling, its wire form, and the burn device.
//!
//! `cpu` is burn's flex backend (rayon threads, SIMD kernels), always built. With a GPU cargo
//! feature, `vulkan:N` (or `gpu:N`) is the N-th discrete GPU through burn's wgpu backend, and
//! `vulkan:auto` the best adapter there is (software ones such as Mesa's lavapipe included).
//! `cuda:N` is accepted as an alias of `vulkan:N` and says so: burn's native CUDA backend needs an
//! LLVM download at build time, which cluster build machines without internet cannot do, so this
//! build drives NVIDIA GPUs through Vulkan.
//!
//! The two GPU features differ in the shader compiler: `gpu` compiles kernels to WGSL and lets
//! naga translate them for the graphics API wgpu settles on (Vulkan on Linux): the path CI runs
//! on Mesa's lavapipe. `gpu-spirv` pins wgpu to Vulkan and compiles to SPIR-V with cubecl's own
//! compiler, which lavapipe crashes on (BENCHMARKS.md, "The GPU build on lavapipe").

use burn::tensor::Device;

/// Whether this binary was built with a GPU feature.
pub const GPU_BUILT: bool = cfg!(feature = "gpu");

/// A compute device as the command line and the wire name it.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum ComputeDevice {
    /// The CPU (flex backend).
    Cpu,
    /// Discrete GPU `N` (wgpu on Vulkan).
    Gpu(u32),
    /// The best adapter Vulkan offers, software ones included.
    GpuAuto,
}

/// The wire index of [`ComputeDevice::GpuAuto`] (no real adapter has it).
pub const AUTO_INDEX: u32 = u32::MAX;

impl ComputeDevice {
    /// Parses `cpu`, `vulkan:N`, `gpu:N`, `vulkan:auto`, `gpu:auto`, or `cuda:N` (an alias of
    /// `vulkan:N`: see [`ComputeDevice::alias_note`]).
    pub fn parse(text: &str) -> Result<ComputeDevice, String> {
        let Some((kind, rest)) = text.split_once(':') else {
            return match text {
                "cpu" => Ok(ComputeDevice::Cpu),
                _ => Err(format!(
                    "device {text:?}: expected cpu, vulkan:N, vulkan:auto or gpu:N (cuda:N is vulkan:N)"
                )),
            };
        };
        match (kind, rest) {
            ("vulkan" | "gpu", "auto") => Ok(ComputeDevice::GpuAuto),
            ("vulkan" | "gpu" | "cuda", n) => n
                .parse::<u32>()
                .ok()
                .filter(|n| *n != AUTO_INDEX)
                .map(ComputeDevice::Gpu)
                .ok_or_else(|| format!("device {text:?}: {n:?} is not a GPU index")),
            _ => Err(format!(
                "device {text:?}: expected cpu, vulkan:N, vulkan:auto or gpu:N (cuda:N is vulkan:N)"
            )),
        }
    }

    /// Parses a comma-separated list (`vulkan:0,vulkan:1`): one slot per device; the same
    /// device twice is an error.
    pub fn parse_list(text: &str) -> Result<Vec<ComputeDevice>, String> {
        let mut out: Vec<ComputeDevice> = Vec::new();
        for part in text.split(',').map(str::trim) {
            let d = ComputeDevice::parse(part)?;
            if out.contains(&d) {
                return Err(format!("device {d} is listed twice in {text:?}"));
            }
            out.push(d);
        }
        Ok(out)
    }

    /// What to tell a user who wrote an alias: `cuda:N` is the Vulkan device `vulkan:N`.
    #[must_use]
    pub fn alias_note(text: &str) -> Option<String> {
        let n = text.strip_prefix("cuda:")?;
        Some(format!(
            "--device {text} is the Vulkan device vulkan:{n} (this build drives NVIDIA GPUs \
             through Vulkan; burn's CUDA backend is not built): write vulkan:{n}"
        ))
    }

    /// Whether this binary can run on the device here: `Err` says why not (a CPU-only build, a
    /// GPU index past the discrete GPUs the driver lists, no Vulkan adapter at all). Asks the
    /// Vulkan driver, so a peer checks its devices once, at start.
    pub fn check_present(self) -> Result<(), String> {
        match self {
            ComputeDevice::Cpu => Ok(()),
            gpu if !GPU_BUILT => Err(not_built(&gpu.to_string())),
            ComputeDevice::Gpu(n) => {
                let found = discrete_gpus();
                if (n as usize) < found {
                    return Ok(());
                }
                Err(format!(
                    "{self}: no such GPU: the Vulkan driver lists {found} discrete GPU(s) \
                     (vulkan:auto takes the best adapter, software ones such as lavapipe included)"
                ))
            }
            ComputeDevice::GpuAuto if adapters() > 0 => Ok(()),
            ComputeDevice::GpuAuto => Err(format!(
                "{self}: no Vulkan adapter found: install the GPU's Vulkan driver (or Mesa's \
                 software one, Debian's mesa-vulkan-drivers)"
            )),
        }
    }

    /// `--gpus all`: one device per discrete GPU the GPU backend reaches, in its order.
    pub fn all_gpus() -> Result<Vec<ComputeDevice>, String> {
        if !GPU_BUILT {
            return Err(not_built("--gpus all"));
        }
        let found = discrete_gpus();
        if found == 0 {
            return Err(
                "--gpus all: no discrete GPU found (a software adapter such as lavapipe is not \
                        counted: name it with --device vulkan:auto)"
                    .to_owned(),
            );
        }
        Ok((0..found).map(|n| ComputeDevice::Gpu(n as u32)).collect())
    }

    /// The wire form, for capability matching.
    pub fn to_wire(self) -> protocol::Device {
        match self {
            ComputeDevice::Cpu => protocol::Device::Cpu,
            ComputeDevice::Gpu(n) => protocol::Device::Wgpu(n),
            ComputeDevice::GpuAuto => protocol::Device::Wgpu(AUTO_INDEX),
        }
    }

    /// The burn device (not differentiable; training adds autodiff itself).
    pub fn burn(self) -> Result<Device, String> {
        match self {
            ComputeDevice::Cpu => Ok(Device::flex()),
            #[cfg(feature = "gpu")]
            ComputeDevice::Gpu(n) => Ok(gpu_device(DeviceKind::DiscreteGpu(n as usize))),
            #[cfg(feature = "gpu")]
            ComputeDevice::GpuAuto => Ok(gpu_device(DeviceKind::DefaultDevice)),
            #[cfg(not(feature = "gpu"))]
            gpu => Err(not_built(&gpu.to_string())),
        }
    }
}

/// What a CPU-only binary says of a GPU device.
fn not_built(what: &str) -> String {
    format!(
        "{what}: this binary was built without GPU support (--no-default-features); rebuild \
         with the default features: `cargo build --release --bin sweep`"
    )
}

#[cfg(feature = "gpu")]
use burn::tensor::DeviceKind;

/// The GPU backend's device of `kind`: on the API wgpu settles on (WGSL kernels) with `gpu`,
/// pinned to Vulkan (SPIR-V kernels) with `gpu-spirv`.
#[cfg(all(feature = "gpu", not(feature = "gpu-spirv")))]
fn gpu_device(kind: DeviceKind) -> Device {
    Device::wgpu(kind)
}

#[cfg(feature = "gpu-spirv")]
fn gpu_device(kind: DeviceKind) -> Device {
    Device::vulkan(kind)
}

/// Every adapter the GPU backend lists (discrete, integrated, software).
#[cfg(feature = "gpu")]
fn listed() -> Vec<Device> {
    #[cfg(not(feature = "gpu-spirv"))]
    let listed = Device::enumerate(burn::tensor::DeviceType::Wgpu);
    #[cfg(feature = "gpu-spirv")]
    let listed = Device::enumerate(burn::tensor::DeviceType::Vulkan);
    listed.to_vec()
}

/// Discrete GPUs the backend lists: `DiscreteGpu(0..n)` are the ones it enumerates.
#[cfg(feature = "gpu")]
fn discrete_gpus() -> usize {
    let listed = listed();
    (0..).take_while(|&n| listed.contains(&gpu_device(DeviceKind::DiscreteGpu(n)))).count()
}

#[cfg(feature = "gpu")]
fn adapters() -> usize {
    listed().len()
}

#[cfg(not(feature = "gpu"))]
fn discrete_gpus() -> usize {
    0
}

#[cfg(not(feature = "gpu"))]
fn adapters() -> usize {
    0
}

impl std::fmt::Display for ComputeDevice {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ComputeDevice::Cpu => write!(f, "cpu"),
            ComputeDevice::Gpu(n) => write!(f, "vulkan:{n}"),
            ComputeDevice::GpuAuto => write!(f, "vulkan:auto"),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_spellings_and_names_bad_ones() {
        assert_eq!(ComputeDevice::parse("cpu"), Ok(ComputeDevice::Cpu));
        assert_eq!(ComputeDevice::parse("vulkan:1"), Ok(ComputeDevice::Gpu(1)));
        assert_eq!(ComputeDevice::parse("gpu:0"), Ok(ComputeDevice::Gpu(0)));
        assert_eq!(ComputeDevice::parse("cuda:1"), Ok(ComputeDevice::Gpu(1)));
        assert_eq!(ComputeDevice::parse("vulkan:auto"), Ok(ComputeDevice::GpuAuto));
        assert_eq!(ComputeDevice::parse("gpu:auto"), Ok(ComputeDevice::GpuAuto));
        assert!(ComputeDevice::parse("cuda:auto").unwrap_err().contains("not a GPU index"));
        assert!(ComputeDevice::parse("vulkan:x").unwrap_err().contains("not a GPU index"));
        assert!(ComputeDevice::parse("vulkan:4294967295").is_err(), "the auto index is no GPU's");
        assert!(ComputeDevice::parse("tpu").unwrap_err().contains("expected cpu, vulkan:N"));
        assert!(ComputeDevice::parse("tpu:0").unwrap_err().contains("expected cpu, vulkan:N"));
        assert_eq!(ComputeDevice::Gpu(2).to_string(), "vulkan:2");
        assert_eq!(ComputeDevice::GpuAuto.to_string(), "vulkan:auto");
        assert_eq!(ComputeDevice::GpuAuto.to_wire(), protocol::Device::Wgpu(AUTO_INDEX));
        assert!(ComputeDevice::Cpu.burn().is_ok());
        if !GPU_BUILT {
            assert!(ComputeDevice::Gpu(0).burn().unwrap_err().contains("--bin sweep`"));
            assert!(ComputeDevice::GpuAuto.burn().unwrap_err().starts_with("vulkan:auto"));
            let all = ComputeDevice::all_gpus().unwrap_err();
            assert!(all.starts_with("--gpus all: this binary was built without GPU"), "{all}");
            let absent = ComputeDevice::Gpu(1).check_present().unwrap_err();
            assert!(absent.starts_with("vulkan:1: this binary was built without GPU"), "{absent}");
        }
        assert_eq!(ComputeDevice::Cpu.check_present(), Ok(()));
        // No machine has 4 billion GPUs: a GPU build names how many the driver lists.
        let absent = ComputeDevice::Gpu(u32::MAX - 1).check_present().unwrap_err();
        let why = if GPU_BUILT { "no such GPU: the Vulkan driver lists" } else { "built without" };
        assert!(absent.contains(why), "{absent}");
    }

    #[test]
    fn a_device_list_gives_one_slot_each_and_cuda_says_it_is_vulkan() {
        let list = ComputeDevice::parse_list("vulkan:0, vulkan:1,cuda:2").unwrap();
        assert_eq!(list, [ComputeDevice::Gpu(0), ComputeDevice::Gpu(1), ComputeDevice::Gpu(2)]);
        let twice = ComputeDevice::parse_list("vulkan:0,cuda:0").unwrap_err();
        assert!(twice.contains("vulkan:0 is listed twice"), "{twice}");
        let note = ComputeDevice::alias_note("cuda:3").unwrap();
        assert!(note.contains("the Vulkan device vulkan:3") && note.contains("write vulkan:3"));
        assert_eq!(ComputeDevice::alias_note("vulkan:3"), None);
    }
}
