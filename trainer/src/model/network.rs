//! Everything a run trains: MinkUNet and the SCC metric learner on its last decoder features.
//! One module, so one optimiser and one checkpoint section cover both.

use burn::module::Module;
use burn::tensor::Device;

use crate::model::{MetricLearner, MetricLearnerConfig, MinkUNet, MinkUNetConfig};
use crate::sparse::SparseError;

/// Random stream of the metric learner's initialisation, apart from MinkUNet's.
const STREAM_METRIC: u64 = 0x6d65_7472_6963_5f6c;

/// The trained parameters of a run.
#[derive(Module, Debug)]
pub struct Network {
    /// The segmentation backbone; the only part inference needs.
    pub unet: MinkUNet,
    /// SCC's projection head (unused by recipes without L_SCC, still saved).
    pub metric: MetricLearner,
}

impl Network {
    /// A freshly initialised network; the metric learner's seed derives from the model's.
    pub fn init(cfg: &MinkUNetConfig, device: &Device) -> Result<Network, SparseError> {
        let unet = cfg.init(device)?;
        let metric = MetricLearnerConfig::new(cfg.channels().planes[7])
            .with_seed(cfg.seed ^ STREAM_METRIC)
            .init(device)?;
        Ok(Network { unet, metric })
    }
}

/// Every float tensor of a module (parameters and batch-norm running statistics) with its path,
/// in the module's field order.
pub fn float_tensors<M: Module>(module: &M) -> Vec<(String, burn::tensor::TensorData)> {
    struct Collect {
        path: Vec<String>,
        out: Vec<(String, burn::tensor::TensorData)>,
    }
    impl burn::module::ModuleVisitor for Collect {
        fn enter_module(&mut self, name: &str, _container_type: &str) {
            self.path.push(name.to_string());
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(
            &mut self,
            param: &burn::module::Param<burn::tensor::Tensor<D>>,
        ) {
            self.out.push((self.path.join("."), param.val().into_data()));
        }
    }
    let mut c = Collect { path: Vec::new(), out: Vec::new() };
    module.visit(&mut c);
    c.out
}

/// Every float tensor of a module as `(path, f32 bit patterns)`, in the module's field order:
/// what "identical weights" means, since burn's parameter ids are random per process and take
/// no part in the arithmetic.
pub fn tensor_bits<M: Module>(module: &M) -> Vec<(String, Vec<u32>)> {
    float_tensors(module)
        .into_iter()
        .map(|(path, data)| {
            let data = data.convert::<f32>();
            let bits = data.as_slice::<f32>().map(|v| v.iter().map(|x| x.to_bits()).collect());
            (path, bits.unwrap_or_default())
        })
        .collect()
}
