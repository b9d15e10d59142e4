//! MinkUNet14/18/34 (MinkowskiEngine's `MinkUNet{14,18,34}C` layout) on sparse tensors, with a
//! width multiplier on every channel count.
//!
//! Stem 5³ conv → 32w, BN, ReLU. Encoder: four stride-2 2³ convs (channels kept), each with BN +
//! ReLU and then the stage's BasicBlocks (32, 64, 128, 256)·w; the bottleneck is at stride 16.
//! Decoder: four transposed stride-2 convs to (256, 128, 96, 96)·w with BN + ReLU, each followed
//! by concatenation with the encoder output of the same stride (the stem output at stride 1) and
//! the stage's blocks. Head: 1×1×1 conv with bias to the classes. Convolutions have no bias
//! except the head's, and start Kaiming-normal (fan_out); batch norms start at γ = 1, β = 0.

use burn::module::Module;
use burn::tensor::Device;

use super::maps::{NetMaps, UNET_DEPTH};
use crate::sparse::{
    DeviceMap, SparseBatchNorm, SparseConv, SparseConvConfig, SparseError, SparseTensor,
};
use lidar::rng::SplitMix64;

/// Random stream of parameter initialisation.
const STREAM_INIT: u64 = 0x6d69_6e6b_756e_6574;

/// The three depths: BasicBlocks per stage (encoder 1–4, decoder 5–8).
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Depth {
    /// Layers (1, 1, 1, 1, 1, 1, 1, 1).
    MinkUNet14,
    /// Layers (2, 2, 2, 2, 2, 2, 2, 2).
    MinkUNet18,
    /// Layers (2, 3, 4, 6, 2, 2, 2, 2).
    MinkUNet34,
}

impl Depth {
    /// BasicBlocks per stage: encoder stages 1–4, then decoder stages 5–8.
    pub fn layers(self) -> [usize; 8] {
        match self {
            Depth::MinkUNet14 => [1; 8],
            Depth::MinkUNet18 => [2; 8],
            Depth::MinkUNet34 => [2, 3, 4, 6, 2, 2, 2, 2],
        }
    }
}

/// Stem channels at width 1.
pub const STEM_CHANNELS: usize = 32;
/// Stage channels at width 1: encoder (32, 64, 128, 256), decoder (256, 128, 96, 96).
pub const PLANES: [usize; 8] = [32, 64, 128, 256, 256, 128, 96, 96];

/// Everything that decides a MinkUNet's shape and initial parameters.
#[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct MinkUNetConfig {
    /// Blocks per stage.
    pub depth: Depth,
    /// Multiplier on every channel count (1.0 for the paper's network).
    pub width: f64,
    /// Input feature channels (1: the constant feature).
    pub in_channels: usize,
    /// Output classes (10 common classes).
    pub num_classes: usize,
    /// Seed of the parameter initialisation.
    pub seed: u64,
}

/// Channel counts after the width multiplier.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Channels {
    /// Stem output.
    pub stem: usize,
    /// Output of each stage (encoder 1–4, decoder 5–8).
    pub planes: [usize; 8],
}

impl MinkUNetConfig {
    /// The paper's network of `depth`: width 1, one input channel, 10 classes, seed 0.
    pub fn new(depth: Depth) -> Self {
        MinkUNetConfig {
            depth,
            width: 1.0,
            in_channels: 1,
            num_classes: lidar::NUM_CLASSES,
            seed: 0,
        }
    }

    /// The same with another width multiplier.
    pub fn with_width(self, width: f64) -> Self {
        MinkUNetConfig { width, ..self }
    }

    /// The same with another seed.
    pub fn with_seed(self, seed: u64) -> Self {
        MinkUNetConfig { seed, ..self }
    }

    /// Checks the values that can be out of range.
    pub fn validate(&self) -> Result<(), SparseError> {
        if !(self.width.is_finite() && self.width > 0.0 && self.width <= 16.0) {
            return Err(SparseError::Config {
                key: "width",
                detail: format!("{}: need a multiplier in (0, 16]", self.width),
            });
        }
        if self.in_channels == 0 {
            return Err(SparseError::Config {
                key: "in_channels",
                detail: "0: need at least 1".into(),
            });
        }
        if self.num_classes == 0 {
            return Err(SparseError::Config {
                key: "num_classes",
                detail: "0: need at least 1".into(),
            });
        }
        Ok(())
    }

    /// Channel counts: `max(1, round(c · width))` of every width-1 count.
    pub fn channels(&self) -> Channels {
        let scale = |c: usize| ((c as f64 * self.width).round() as usize).max(1);
        Channels { stem: scale(STEM_CHANNELS), planes: PLANES.map(scale) }
    }

    /// A network with parameters drawn from `seed` (deterministic: the same config gives the
    /// same parameters bit for bit).
    pub fn init(&self, device: &Device) -> Result<MinkUNet, SparseError> {
        self.validate()?;
        let ch = self.channels();
        let layers = self.depth.layers();
        let mut rng = SplitMix64::for_stream(self.seed, STREAM_INIT, 0);
        let mut conv_bn = |cin: usize, cout: usize, kv: usize| -> Result<ConvBn, SparseError> {
            Ok(ConvBn {
                conv: SparseConvConfig::new(cin, cout, kv).init(&mut rng, device)?,
                bn: SparseBatchNorm::new(cout, device),
            })
        };
        let stem = conv_bn(self.in_channels, ch.stem, 125)?;
        let mut inplanes = ch.stem;
        let mut down = Vec::with_capacity(UNET_DEPTH);
        let mut encoder = Vec::with_capacity(UNET_DEPTH);
        for (&planes, &blocks) in ch.planes.iter().zip(&layers).take(UNET_DEPTH) {
            down.push(conv_bn(inplanes, inplanes, 8)?);
            encoder.push(stage(&mut conv_bn, inplanes, planes, blocks)?);
            inplanes = planes;
        }
        // Skip channels at strides 8, 4, 2, 1: encoder stages 3, 2, 1 and the stem.
        let skips = [ch.planes[2], ch.planes[1], ch.planes[0], ch.stem];
        let mut up = Vec::with_capacity(UNET_DEPTH);
        let mut decoder = Vec::with_capacity(UNET_DEPTH);
        for (j, skip) in skips.into_iter().enumerate() {
            let s = UNET_DEPTH + j;
            up.push(conv_bn(inplanes, ch.planes[s], 8)?);
            decoder.push(stage(&mut conv_bn, ch.planes[s] + skip, ch.planes[s], layers[s])?);
            inplanes = ch.planes[s];
        }
        let head = SparseConvConfig::new(inplanes, self.num_classes, 1)
            .with_bias(true)
            .init(&mut rng, device)?;
        Ok(MinkUNet { stem, down, encoder, up, decoder, head })
    }
}

/// `blocks` BasicBlocks from `cin` to `cout` channels (the first one changes the width).
fn stage(
    conv_bn: &mut impl FnMut(usize, usize, usize) -> Result<ConvBn, SparseError>,
    cin: usize,
    cout: usize,
    blocks: usize,
) -> Result<Stage, SparseError> {
    let mut out = Vec::with_capacity(blocks);
    for b in 0..blocks {
        let inp = if b == 0 { cin } else { cout };
        out.push(BasicBlock {
            a: conv_bn(inp, cout, 27)?,
            b: conv_bn(cout, cout, 27)?,
            proj: if inp != cout { Some(conv_bn(inp, cout, 1)?) } else { None },
        });
    }
    Ok(Stage { blocks: out })
}

/// A convolution followed by batch norm.
#[derive(Module, Debug)]
pub struct ConvBn {
    /// The convolution (no bias).
    pub conv: SparseConv,
    /// Its batch norm.
    pub bn: SparseBatchNorm,
}

impl ConvBn {
    /// Submanifold conv + BN on `x`'s voxels.
    fn subm(&self, x: &SparseTensor, map: &DeviceMap) -> Result<SparseTensor, SparseError> {
        self.bn.forward(&self.conv.forward_subm(x, map)?)
    }

    /// Conv + BN onto another level's voxels.
    fn to_level(
        &self,
        x: &SparseTensor,
        map: &DeviceMap,
        maps: &NetMaps,
        level: usize,
    ) -> Result<SparseTensor, SparseError> {
        let y = self.conv.forward(x, map, maps.coords[level].clone(), 1 << level)?;
        self.bn.forward(&y)
    }
}

/// A residual block: `relu(bn(conv(relu(bn(conv(x))))) + shortcut(x))` with two 3³ submanifold
/// convolutions; the shortcut is a 1×1×1 conv + BN when the width changes, else the identity.
#[derive(Module, Debug)]
pub struct BasicBlock {
    /// First conv + BN.
    pub a: ConvBn,
    /// Second conv + BN.
    pub b: ConvBn,
    /// Projection shortcut.
    pub proj: Option<ConvBn>,
}

impl BasicBlock {
    /// # Shapes
    /// - `x`: `[N, C_in]`, output `[N, C_out]` on the same voxels
    pub fn forward(&self, x: SparseTensor, map: &DeviceMap) -> Result<SparseTensor, SparseError> {
        let h = self.a.subm(&x, map)?.relu();
        let h = self.b.subm(&h, map)?;
        let shortcut = match &self.proj {
            Some(p) => p.bn.forward(&p.conv.forward_pointwise(&x)?)?,
            None => x,
        };
        Ok(h.add_residual(shortcut)?.relu())
    }
}

/// The blocks of one stage.
#[derive(Module, Debug)]
pub struct Stage {
    /// Blocks in order.
    pub blocks: Vec<BasicBlock>,
}

impl Stage {
    fn forward(&self, mut x: SparseTensor, map: &DeviceMap) -> Result<SparseTensor, SparseError> {
        for b in &self.blocks {
            x = b.forward(x, map)?;
        }
        Ok(x)
    }
}

/// What one forward pass returns.
#[derive(Clone, Debug)]
pub struct MinkUNetOutput {
    /// Class logits `[N, classes]` at stride 1.
    pub logits: SparseTensor,
    /// Last decoder features `[N, 96w]` at stride 1 (the SCC metric learner's input).
    pub features: SparseTensor,
    /// Bottleneck features `[N₁₆, 256w]` at stride 16 (SIFC and feature consistency).
    pub bottleneck: SparseTensor,
}

/// The network.
#[derive(Module, Debug)]
pub struct MinkUNet {
    /// 5³ stem.
    pub stem: ConvBn,
    /// Stride-2 2³ convs of the encoder.
    pub down: Vec<ConvBn>,
    /// Encoder stages (strides 2, 4, 8, 16).
    pub encoder: Vec<Stage>,
    /// Transposed stride-2 convs of the decoder.
    pub up: Vec<ConvBn>,
    /// Decoder stages (strides 8, 4, 2, 1).
    pub decoder: Vec<Stage>,
    /// 1×1×1 classifier with bias.
    pub head: SparseConv,
}

impl MinkUNet {
    /// Input channels.
    pub fn in_channels(&self) -> usize {
        self.stem.conv.dims()[1]
    }

    /// Classes.
    pub fn num_classes(&self) -> usize {
        self.head.dims()[2]
    }

    /// One forward pass over `input` (stride 1, on `maps.coords[0]`).
    ///
    /// # Shapes
    /// - `input`: `[N, C_in]`
    /// - logits `[N, classes]`, features `[N, 96w]`, bottleneck `[N₁₆, 256w]`
    pub fn forward(
        &self,
        input: SparseTensor,
        maps: &NetMaps,
    ) -> Result<MinkUNetOutput, SparseError> {
        if maps.depth() != UNET_DEPTH || maps.coords.len() != UNET_DEPTH + 1 {
            return Err(SparseError::Coords {
                op: "MinkUNet",
                detail: format!(
                    "kernel maps have {} stages, the network {UNET_DEPTH}",
                    maps.depth()
                ),
            });
        }
        if input.stride() != 1 || input.len() != maps.coords[0].len() {
            return Err(SparseError::Coords {
                op: "MinkUNet input",
                detail: format!(
                    "{} voxels at stride {}, the maps have {} at stride 1",
                    input.len(),
                    input.stride(),
                    maps.coords[0].len()
                ),
            });
        }
        let x0 = self.stem.subm(&input, &maps.stem)?.relu();
        let mut skips = vec![x0.clone()];
        let mut x = x0;
        for l in 0..UNET_DEPTH {
            let y = self.down[l].to_level(&x, &maps.down[l], maps, l + 1)?.relu();
            x = self.encoder[l].forward(y, &maps.subm[l + 1])?;
            if l + 1 < UNET_DEPTH {
                skips.push(x.clone());
            }
        }
        let bottleneck = x.clone();
        for j in 0..UNET_DEPTH {
            let l = UNET_DEPTH - 1 - j;
            let y = self.up[j].to_level(&x, &maps.up[l], maps, l)?.relu();
            let skip = skips.pop().expect("invariant: one skip per decoder stage");
            x = self.decoder[j].forward(y.cat(skip)?, &maps.subm[l])?;
        }
        let logits = self.head.forward_pointwise(&x)?;
        Ok(MinkUNetOutput { logits, features: x, bottleneck })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::sparse::testing::{random_coords, values};
    use burn::module::Module;
    use burn::tensor::{Int, Tensor, TensorData};
    use lidar::kernel_map::Coord;

    /// A tiny two-item cloud: about 220 voxels in `[-6, 6)³`.
    fn cloud(seed: u64) -> Vec<Coord> {
        random_coords(&mut SplitMix64::new(seed), 2, -6, 6, 0.065)
    }

    fn ones(n: usize, device: &Device) -> Tensor<2> {
        Tensor::ones([n, 1], device)
    }

    /// Trainable parameters (PyTorch's count: conv kernels, the head's bias, BN γ and β) and BN
    /// channels, summed straight from the layer list of the module docs.
    fn formula(layers: [usize; 8], w: f64, cin: usize, classes: usize) -> (usize, usize) {
        let s = |c: usize| ((c as f64 * w).round() as usize).max(1);
        let (st, p) = (s(32), [32, 64, 128, 256, 256, 128, 96, 96].map(s));
        // A BasicBlock: two 3³ convs with BN, plus a 1×1×1 conv with BN when the width changes.
        let block = |i: usize, o: usize| {
            let (params, bn) = (27 * i * o + 27 * o * o + 4 * o, 2 * o);
            if i == o { (params, bn) } else { (params + i * o + 2 * o, bn + o) }
        };
        let mut params = 125 * cin * st + 2 * st;
        let mut bn = st;
        let stage = |i: usize, o: usize, n: usize, params: &mut usize, bn: &mut usize| {
            for b in 0..n {
                let (q, c) = block(if b == 0 { i } else { o }, o);
                *params += q;
                *bn += c;
            }
        };
        let mut inp = st;
        for l in 0..4 {
            params += 8 * inp * inp + 2 * inp;
            bn += inp;
            stage(inp, p[l], layers[l], &mut params, &mut bn);
            inp = p[l];
        }
        for (j, skip) in [p[2], p[1], p[0], st].into_iter().enumerate() {
            let o = p[4 + j];
            params += 8 * inp * o + 2 * o;
            bn += o;
            stage(o + skip, o, layers[4 + j], &mut params, &mut bn);
            inp = o;
        }
        (params + inp * classes + classes, bn)
    }

    #[test]
    fn outputs_have_the_documented_shapes_and_strides_at_every_depth() {
        let device = Device::flex();
        let coords = cloud(1);
        let maps = NetMaps::build(&coords, &device).expect("valid coords");
        for depth in [Depth::MinkUNet14, Depth::MinkUNet18, Depth::MinkUNet34] {
            let cfg = MinkUNetConfig::new(depth).with_width(0.25);
            let net = cfg.init(&device).expect("valid config");
            let input = maps.input(ones(coords.len(), &device)).expect("rows fit");
            let out = net.forward(input, &maps).expect("forward");
            assert_eq!(out.logits.feats().dims(), [coords.len(), 10], "{depth:?}");
            assert_eq!(out.logits.stride(), 1);
            assert_eq!(out.features.feats().dims(), [coords.len(), 24], "{depth:?}");
            assert_eq!(out.features.stride(), 1);
            assert_eq!(out.features.coords()[..], coords[..]);
            assert_eq!(out.bottleneck.feats().dims(), [maps.coords[4].len(), 64], "{depth:?}");
            assert_eq!(out.bottleneck.stride(), 16);
            assert!(values(out.logits.into_feats()).iter().all(|v| v.is_finite()));
        }
    }

    #[test]
    fn parameter_counts_match_the_layer_list_formula() {
        let device = Device::flex();
        for depth in [Depth::MinkUNet14, Depth::MinkUNet18, Depth::MinkUNet34] {
            for w in [0.25, 0.5] {
                let net = MinkUNetConfig::new(depth).with_width(w).init(&device).expect("valid");
                let (params, bn) = formula(depth.layers(), w, 1, 10);
                // burn also counts each batch norm's running mean and variance.
                assert_eq!(net.num_params(), params + 2 * bn, "{depth:?} at width {w}");
            }
        }
        // MinkUNet34 at width 1 with one input channel and 10 classes; the same formula with 3
        // inputs and 20 classes gives MinkowskiEngine's MinkUNet34C count, 37 856 052.
        assert_eq!(formula(Depth::MinkUNet34.layers(), 1.0, 1, 10).0, 37_847_082);
        assert_eq!(formula(Depth::MinkUNet34.layers(), 1.0, 3, 20).0, 37_856_052);
        assert_eq!(formula(Depth::MinkUNet18.layers(), 1.0, 1, 10).0, 21_695_274);
        assert_eq!(formula(Depth::MinkUNet14.layers(), 1.0, 1, 10).0, 11_571_882);
    }

    #[test]
    fn the_seed_decides_the_logits_bit_for_bit() {
        let device = Device::flex();
        let coords = cloud(2);
        let maps = NetMaps::build(&coords, &device).expect("valid coords");
        let run = |seed: u64| {
            let net = MinkUNetConfig::new(Depth::MinkUNet18)
                .with_width(0.25)
                .with_seed(seed)
                .init(&device)
                .expect("valid");
            let input = maps.input(ones(coords.len(), &device)).expect("rows fit");
            let logits = net.forward(input, &maps).expect("forward").logits.into_feats();
            logits.into_data().try_to_vec::<f32>().expect("f32")
        };
        let a = run(11);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a), bits(&run(11)));
        assert_ne!(bits(&a), bits(&run(12)));
    }

    #[test]
    fn bad_configs_and_inputs_are_errors() {
        let device = Device::flex();
        let e = MinkUNetConfig::new(Depth::MinkUNet14)
            .with_width(0.0)
            .init(&device)
            .expect_err("width");
        assert!(e.to_string().contains("config width: 0"), "{e}");
        let e = MinkUNetConfig { num_classes: 0, ..MinkUNetConfig::new(Depth::MinkUNet14) }
            .init(&device)
            .expect_err("classes");
        assert!(e.to_string().contains("num_classes"), "{e}");
        let coords = cloud(3);
        let maps = NetMaps::build(&coords, &device).expect("valid coords");
        let net =
            MinkUNetConfig::new(Depth::MinkUNet14).with_width(0.125).init(&device).expect("valid");
        let two = maps.input(Tensor::ones([coords.len(), 2], &device)).expect("rows fit");
        let e = net.forward(two, &maps).expect_err("input channels");
        assert!(e.to_string().contains("2 input channels, the layer expects 1"), "{e}");
    }

    /// A tiny MinkUNet14 learns four classes on one ~220-voxel batch: forward and backward
    /// through every sparse op and batch norm work together.
    #[test]
    fn a_tiny_network_overfits_one_batch() {
        use burn::nn::loss::CrossEntropyLossConfig;
        use burn::optim::{AdamConfig, GradientsParams};

        let device = Device::flex().autodiff();
        let coords = cloud(4);
        let maps = NetMaps::build(&coords, &device).expect("valid coords");
        // Labels from the geometry with a little salt, so the network must use its receptive
        // field: the parity of x + y and the sign of z.
        let labels: Vec<i64> = coords
            .iter()
            .map(|c| i64::from(((c[1] + c[2]).rem_euclid(2)) * 2 + i32::from(c[3] >= 0)))
            .collect();
        let targets = Tensor::<1, Int>::from_data(TensorData::new(labels, [coords.len()]), &device);
        let mut net = MinkUNetConfig::new(Depth::MinkUNet14)
            .with_width(0.25)
            .with_seed(3)
            .init(&device)
            .expect("valid");
        let ce = CrossEntropyLossConfig::new().init(&device);
        let mut optim = AdamConfig::new().init();
        let mut losses = Vec::new();
        for _ in 0..40 {
            let input = maps.input(ones(coords.len(), &device)).expect("rows fit");
            let logits = net.forward(input, &maps).expect("forward").logits.into_feats();
            let loss = ce.forward(logits, targets.clone());
            losses.push(loss.clone().into_scalar::<f32>());
            let grads = GradientsParams::from_grads(loss.backward(), &net);
            net = optim.step(1e-2, net, grads);
        }
        let last = *losses.last().expect("steps ran");
        assert!(losses[0] > 1.0, "initial loss {} should be near ln 10", losses[0]);
        assert!(last < 0.1, "loss fell only to {last}: {losses:?}");
    }
}
