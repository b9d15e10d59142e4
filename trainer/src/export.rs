//! A trained network out of the tool: the MinkUNet of a checkpoint as a SafeTensors file
//! (Hugging Face's format, read by `safetensors` in Python with numpy alone), written and read
//! back through burn's store.
//!
//! Only the segmentation backbone is exported (what inference needs); the SCC metric learner
//! stays in the checkpoint. Every tensor is float32, named by its path in [`MinkUNet`]:
//!
//! | name | shape | what |
//! |---|---|---|
//! | `stem.conv.weight` | `[125, C_in, C0]` | 5³ submanifold conv, one `[C_in, C_out]` matrix per offset |
//! | `stem.bn.{gamma,beta,running_mean,running_var}` | `[C0]` | batch norm (ε 1e-5, unbiased running variance) |
//! | `down.L.conv.weight`, `down.L.bn.*` | `[8, C, C]`, `[C]` | stride-2 conv of stage L (0–3) |
//! | `encoder.L.blocks.B.{a,b}.conv.weight`, `…bn.*` | `[27, C, C']` | BasicBlock B of stage L |
//! | `encoder.L.blocks.B.proj.conv.weight`, `…proj.bn.*` | `[1, C, C']` | 1×1×1 projection, when C ≠ C' |
//! | `up.J.conv.weight`, `up.J.bn.*` | `[8, C, C']` | transposed stride-2 conv of decoder stage J (0–3) |
//! | `decoder.J.blocks.B.…` | as `encoder` | decoder BasicBlocks (their first input: up ⧺ skip) |
//! | `head.weight`, `head.bias` | `[1, C7, 10]`, `[10]` | 1×1×1 classifier: logits of classes 1..10 |
//!
//! A convolution's weight is `[K, C_in, C_out]` with offsets `k` in lexicographic order of
//! `(dx, dy, dz)` (`lidar::kernel_map::cube_offsets`; for 2³, `dx, dy, dz ∈ {0, 1}`), and
//! `out[i] += x[j] · W[k]` for each pair of the offset's kernel map. The file's metadata holds
//! the run (`dglss.run_spec`, JSON), the step, which checkpoint it is, the class names and this
//! layout, so a file read without the tool says what it is.

use std::collections::HashMap;

use burn::store::{ModuleSnapshot, SafetensorsStore};
use burn::tensor::Device;
use protocol::run::RunSpec;

use crate::model::MinkUNet;
use crate::train::{TrainError, TrainPlan};

/// Metadata key of the run's spec (JSON): the network's configuration, and the run it came from.
pub const META_RUN_SPEC: &str = "dglss.run_spec";
/// Metadata key of the step the network was saved at.
pub const META_STEP: &str = "dglss.step";
/// Metadata key of which checkpoint it is (`final` or `best`).
pub const META_CHECKPOINT: &str = "dglss.checkpoint";
/// Metadata key of the class names, comma-separated, in logit order.
pub const META_CLASSES: &str = "dglss.classes";
/// Metadata key of the weight layout's description.
pub const META_LAYOUT: &str = "dglss.layout";

const LAYOUT: &str = "conv weight [K, C_in, C_out], offsets lexicographic in (dx, dy, dz); \
    out[i] += x[j] W[k] over the kernel map's pairs; batch norm eps 1e-5";

/// What an exported file says about itself.
#[derive(Clone, Debug, PartialEq)]
pub struct ExportInfo {
    /// The run it was trained by.
    pub spec: RunSpec,
    /// Steps done when it was saved.
    pub step: u64,
    /// `final` or `best`.
    pub checkpoint: String,
}

/// The SafeTensors bytes of `unet`, with `info` in the metadata.
pub fn safetensors_bytes(unet: &MinkUNet, info: &ExportInfo) -> Result<Vec<u8>, TrainError> {
    let bad = |e: String| TrainError::Checkpoint(format!("safetensors export: {e}"));
    let spec = serde_json::to_string(&info.spec).map_err(|e| bad(e.to_string()))?;
    let mut store = SafetensorsStore::from_bytes(None)
        .metadata(META_RUN_SPEC, spec)
        .metadata(META_STEP, info.step.to_string())
        .metadata(META_CHECKPOINT, info.checkpoint.clone())
        .metadata(META_CLASSES, lidar::labels::CLASS_NAMES.join(","))
        .metadata(META_LAYOUT, LAYOUT);
    unet.save_into(&mut store).map_err(|e| bad(e.to_string()))?;
    store.get_bytes().map_err(|e| bad(e.to_string()))
}

/// Reads a file written by [`safetensors_bytes`]: the network, initialised from the spec in its
/// metadata and then loaded with every tensor (a missing, extra or misshapen one is an error).
pub fn from_safetensors(
    bytes: &[u8],
    device: &Device,
) -> Result<(MinkUNet, ExportInfo), TrainError> {
    let bad = |e: String| TrainError::Checkpoint(format!("safetensors file: {e}"));
    let meta = metadata(bytes).map_err(bad)?;
    let get = |key: &str| meta.get(key).ok_or_else(|| bad(format!("no `{key}` in its metadata")));
    let spec: RunSpec = serde_json::from_str(get(META_RUN_SPEC)?)
        .map_err(|e| bad(format!("`{META_RUN_SPEC}`: {e}")))?;
    let step = get(META_STEP)?.parse().map_err(|e| bad(format!("`{META_STEP}`: {e}")))?;
    let checkpoint = get(META_CHECKPOINT)?.clone();
    let plan = TrainPlan::new(&spec)?;
    let mut unet = plan.model.init(device)?;
    // Checked here rather than by the store, so that the message stays short on a big network.
    let mut store = SafetensorsStore::from_bytes(Some(bytes.to_vec())).validate(false);
    let applied = unet.load_from(&mut store).map_err(|e| bad(e.to_string()))?;
    let mut problems: Vec<String> = applied.errors.iter().map(ToString::to_string).collect();
    problems.extend(applied.missing.iter().map(|(path, _)| format!("{path} missing")));
    problems.extend(applied.unused.iter().map(|path| format!("{path} is not in the network")));
    if !problems.is_empty() {
        let more = problems.len().saturating_sub(3);
        problems.truncate(3);
        let more = if more > 0 { format!(" and {more} more") } else { String::new() };
        return Err(bad(format!(
            "does not fit the network of its run spec: {}{more}",
            problems.join("; ")
        )));
    }
    Ok((unet, ExportInfo { spec, step, checkpoint }))
}

/// True when `bytes` look like a SafeTensors file (an 8-byte header length, then `{`).
pub fn is_safetensors(bytes: &[u8]) -> bool {
    bytes.len() > 8 && bytes[8] == b'{'
}

/// The `__metadata__` map of a SafeTensors file: the header is a little-endian u64 length and
/// that many bytes of JSON.
fn metadata(bytes: &[u8]) -> Result<HashMap<String, String>, String> {
    let len = bytes.get(..8).ok_or("shorter than its 8-byte header length")?;
    let len = u64::from_le_bytes(len.try_into().expect("8 bytes"));
    let header = usize::try_from(len)
        .ok()
        .and_then(|n| bytes.get(8..8usize.checked_add(n)?))
        .ok_or_else(|| format!("header length {len} is past the end of the file"))?;
    let header: serde_json::Value =
        serde_json::from_slice(header).map_err(|e| format!("header: {e}"))?;
    let meta = header.get("__metadata__").cloned().unwrap_or_default();
    serde_json::from_value::<Option<HashMap<String, String>>>(meta)
        .map(Option::unwrap_or_default)
        .map_err(|e| format!("__metadata__: {e}"))
}

/// Every float tensor of `unet` with its shape, in field order: the table above, for a run.
pub fn tensor_shapes(unet: &MinkUNet) -> Vec<(String, Vec<usize>)> {
    crate::model::network::float_tensors(unet)
        .into_iter()
        .map(|(path, data)| (path, data.shape().to_vec()))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::network::tensor_bits;

    fn trained_looking_unet(spec: &RunSpec) -> MinkUNet {
        let plan = TrainPlan::new(spec).expect("plan");
        let unet = plan.model.init(&Device::flex()).expect("init");
        // Running statistics that differ from their initial 0 and 1, so a loader that skipped
        // them would be caught.
        let mut unet = unet;
        let c = unet.stem.bn.running_mean.value().dims()[0];
        let mean: Vec<f32> = (0..c).map(|i| 0.25 + i as f32).collect();
        unet.stem.bn.running_mean = burn::module::RunningState::new(
            burn::tensor::Tensor::from_floats(mean.as_slice(), &Device::flex()),
        );
        unet
    }

    #[test]
    fn export_then_import_gives_back_every_tensor_bit_for_bit_and_the_metadata() {
        let spec = crate::train::tests::spec(4, 2);
        let unet = trained_looking_unet(&spec);
        let info = ExportInfo { spec: spec.clone(), step: 4, checkpoint: "final".into() };
        let bytes = safetensors_bytes(&unet, &info).expect("export");
        assert!(is_safetensors(&bytes));
        let (back, read) = from_safetensors(&bytes, &Device::flex()).expect("import");
        assert_eq!(read, info);
        assert_eq!(tensor_bits(&back), tensor_bits(&unet));
        let meta = metadata(&bytes).expect("metadata");
        assert_eq!(meta[META_CLASSES].split(',').count(), 10);
        assert_eq!(meta[META_STEP], "4");
    }

    #[test]
    fn the_names_and_shapes_are_the_documented_ones() {
        // MinkUNet14 at width 0.125: stem 4 channels, planes 4, 8, 16, 32, 32, 16, 12, 12.
        let spec = crate::train::tests::spec(4, 2);
        let shapes = tensor_shapes(&trained_looking_unet(&spec));
        let find = |name: &str| {
            shapes.iter().find(|(n, _)| n == name).map(|(_, s)| s.clone()).unwrap_or_else(|| {
                panic!("{name} not among {:?}", shapes.iter().map(|(n, _)| n).collect::<Vec<_>>())
            })
        };
        assert_eq!(find("stem.conv.weight"), [125, 1, 4]);
        assert_eq!(find("stem.bn.running_var"), [4]);
        assert_eq!(find("down.0.conv.weight"), [8, 4, 4]);
        assert_eq!(find("encoder.0.blocks.0.a.conv.weight"), [27, 4, 4]);
        assert_eq!(find("head.weight")[2], 10);
        assert_eq!(find("head.bias"), [10]);
        assert!(shapes.iter().all(|(n, _)| !n.contains("metric")));
        // Every tensor the file holds is one of these, under the same name and shape.
        let info = ExportInfo { spec, step: 0, checkpoint: "final".into() };
        let bytes = safetensors_bytes(&trained_looking_unet(&info.spec), &info).expect("export");
        let len = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
        let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + len]).unwrap();
        let mut in_file: Vec<(String, Vec<usize>)> = header
            .as_object()
            .unwrap()
            .iter()
            .filter(|(k, _)| *k != "__metadata__")
            .map(|(k, v)| {
                assert_eq!(v["dtype"], "F32", "{k}");
                let shape = v["shape"].as_array().unwrap().iter();
                (k.clone(), shape.map(|d| d.as_u64().unwrap() as usize).collect())
            })
            .collect();
        let mut expected = shapes;
        in_file.sort();
        expected.sort();
        assert_eq!(in_file, expected);
    }

    #[test]
    fn files_that_are_not_an_export_of_a_run_are_refused_with_the_reason() {
        let spec = crate::train::tests::spec(4, 2);
        let unet = trained_looking_unet(&spec);
        let info = ExportInfo { spec: spec.clone(), step: 4, checkpoint: "final".into() };
        let good = safetensors_bytes(&unet, &info).expect("export");
        let err = |bytes: &[u8]| from_safetensors(bytes, &Device::flex()).unwrap_err().to_string();
        assert!(err(&good[..5]).contains("shorter than"), "{}", err(&good[..5]));
        assert!(err(&good[..40]).contains("past the end"), "{}", err(&good[..40]));
        // Another width: the shapes do not fit the spec's network.
        let mut wider = spec;
        wider.model.width = 0.25;
        let other = safetensors_bytes(
            &trained_looking_unet(&wider),
            &ExportInfo { spec: wider, step: 4, checkpoint: "final".into() },
        )
        .expect("export");
        // The wider network's tensors under the narrower spec: same names, other shapes.
        let (wide_net, _) = from_safetensors(&other, &Device::flex()).expect("wide loads");
        let mut store = SafetensorsStore::from_bytes(None)
            .metadata(META_RUN_SPEC, serde_json::to_string(&info.spec).unwrap())
            .metadata(META_STEP, "4")
            .metadata(META_CHECKPOINT, "final");
        wide_net.save_into(&mut store).unwrap();
        let patched = store.get_bytes().unwrap();
        let e = err(&patched);
        assert!(e.contains("does not fit the network of its run spec"), "{e}");
        assert!(e.contains("stem.conv.weight") && e.contains("more"), "{e}");
        assert!(e.len() < 600, "short: {e}");
        // No metadata: not one of ours.
        let mut store = SafetensorsStore::from_bytes(None).clear_metadata();
        unet.save_into(&mut store).unwrap();
        let e = err(&store.get_bytes().unwrap());
        assert!(e.contains("no `dglss.run_spec` in its metadata"), "{e}");
    }
}
