//! Parameters (and optimiser state) to and from safetensors bytes: f32 little-endian tensors
//! by name, plus a string→string metadata map (safetensors' `__metadata__`) for small scalars
//! such as Adam's step count or layer activations.

use safetensors::{tensor::TensorView, Dtype, SafeTensors};
use std::collections::{BTreeMap, HashMap};

#[derive(Debug, thiserror::Error)]
pub enum TensorIoError {
    #[error("safetensors: {0}")]
    Format(#[from] safetensors::SafeTensorError),
    #[error("tensor {name}: dtype {dtype:?}, expected F32")]
    Dtype { name: String, dtype: Dtype },
    #[error("tensor {0} missing")]
    Missing(String),
    #[error("tensor {name}: shape {got:?}, expected {expected:?}")]
    Shape { name: String, got: Vec<usize>, expected: Vec<usize> },
    #[error("metadata {0}: {1}")]
    Metadata(String, String),
}

/// An owned f32 tensor read back from safetensors bytes.
#[derive(Clone, Debug, PartialEq)]
pub struct NamedTensor {
    pub shape: Vec<usize>,
    pub data: Vec<f32>,
}

/// Tensors by name, as read back by [`load_tensors`].
pub type TensorMap = BTreeMap<String, NamedTensor>;

/// Serialise named f32 tensors `(name, shape, data)` and metadata.
pub fn save_tensors(
    tensors: &[(String, Vec<usize>, &[f32])],
    metadata: HashMap<String, String>,
) -> Result<Vec<u8>, TensorIoError> {
    let bytes: Vec<Vec<u8>> =
        tensors.iter().map(|(_, _, d)| d.iter().flat_map(|x| x.to_le_bytes()).collect()).collect();
    let mut views = Vec::with_capacity(tensors.len());
    for ((name, shape, _), b) in tensors.iter().zip(&bytes) {
        views.push((name.clone(), TensorView::new(Dtype::F32, shape.clone(), b)?));
    }
    let meta = if metadata.is_empty() { None } else { Some(metadata) };
    Ok(safetensors::tensor::serialize(views, meta)?)
}

/// Parse safetensors bytes into f32 tensors by name and the metadata map.
pub fn load_tensors(bytes: &[u8]) -> Result<(TensorMap, HashMap<String, String>), TensorIoError> {
    let st = SafeTensors::deserialize(bytes)?;
    let (_, header) = SafeTensors::read_metadata(bytes)?;
    let meta = header.metadata().clone().unwrap_or_default();
    let mut out = BTreeMap::new();
    for (name, view) in st.tensors() {
        if view.dtype() != Dtype::F32 {
            return Err(TensorIoError::Dtype { name, dtype: view.dtype() });
        }
        let data = view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        out.insert(name, NamedTensor { shape: view.shape().to_vec(), data });
    }
    Ok((out, meta))
}

/// Take tensor `name` out of a loaded map, checking its shape.
pub(crate) fn take(map: &mut TensorMap, name: &str, expected: &[usize]) -> Result<Vec<f32>, TensorIoError> {
    let t = map.remove(name).ok_or_else(|| TensorIoError::Missing(name.to_string()))?;
    if t.shape != expected {
        return Err(TensorIoError::Shape { name: name.into(), got: t.shape, expected: expected.to_vec() });
    }
    Ok(t.data)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors() {
        let a = [1.0f32, -2.5, 3.25, f32::MIN_POSITIVE, 0.0, 7.0];
        let b = [0.125f32];
        let mut meta = HashMap::new();
        meta.insert("k".to_string(), "v".to_string());
        let bytes = save_tensors(&[("a".into(), vec![2, 3], &a[..]), ("b".into(), vec![1], &b[..])], meta).unwrap();
        let (mut map, meta) = load_tensors(&bytes).unwrap();
        assert_eq!(meta.get("k").map(String::as_str), Some("v"));
        assert_eq!(take(&mut map, "a", &[2, 3]).unwrap(), a.to_vec());
        assert!(matches!(take(&mut map, "b", &[2]), Err(TensorIoError::Shape { .. })));
        assert!(matches!(take(&mut map, "zz", &[1]), Err(TensorIoError::Missing(_))));
        assert!(load_tensors(&bytes[..bytes.len() - 3]).is_err(), "truncated input is an error");
        assert!(load_tensors(b"garbage").is_err());
    }
}
