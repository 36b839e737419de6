//! Conversions between the detector's parameters (`invs_perception::network::Param`) and the
//! FL representation. Names and shapes are checked, so a detector built with another config
//! cannot be loaded with (or upload) a model of a different layout.

use crate::aggregate::{AggregateError, add_proximal_grad};
use crate::model::{GlobalModel, Manifest, ModelError, ModelUpdate};
use invs_perception::network::Param;
use std::sync::Arc;

/// Why detector parameters and an FL model do not fit together.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AdapterError {
    #[error(transparent)]
    Model(#[from] ModelError),
    #[error(
        "detector tensor {index} is {got_name:?} {got_shape:?}, the model expects {name:?} {shape:?}"
    )]
    Layout {
        index: usize,
        name: String,
        shape: Vec<usize>,
        got_name: String,
        got_shape: Vec<usize>,
    },
    #[error("the detector has {got} tensors, the model {expected}")]
    TensorCount { expected: usize, got: usize },
    #[error(transparent)]
    Aggregate(#[from] AggregateError),
}

/// The manifest (names and shapes, in order) of a detector's parameters.
pub fn manifest_of(params: &[Param]) -> Result<Manifest, ModelError> {
    Manifest::from_named(params.iter().map(|p| (p.name.as_str(), p.shape.as_slice())))
}

/// Checks that `params` has exactly the layout of `manifest`.
pub fn check_layout(manifest: &Manifest, params: &[Param]) -> Result<(), AdapterError> {
    if params.len() != manifest.tensors().len() {
        return Err(AdapterError::TensorCount {
            expected: manifest.tensors().len(),
            got: params.len(),
        });
    }
    for (index, (spec, p)) in manifest.tensors().iter().zip(params).enumerate() {
        if spec.name != p.name || spec.shape != p.shape {
            return Err(AdapterError::Layout {
                index,
                name: spec.name.clone(),
                shape: spec.shape.clone(),
                got_name: p.name.clone(),
                got_shape: p.shape.clone(),
            });
        }
    }
    Ok(())
}

/// The pretrained detector as the initial global model (round 0).
pub fn global_from_params(params: &[Param]) -> Result<GlobalModel, ModelError> {
    let manifest = Arc::new(manifest_of(params)?);
    let mut flat = Vec::new();
    manifest.flatten_into(params.iter().map(|p| p.data.as_slice()), &mut flat)?;
    GlobalModel::new(manifest, flat)
}

/// A vehicle's upload after local training. When the layout matches `global_manifest`, the
/// update shares it; otherwise it carries its own manifest, so the server refuses it with
/// `ManifestMismatch` rather than averaging tensors that do not correspond.
pub fn update_from_params(
    client_id: u32,
    round: u32,
    num_samples: u64,
    global_manifest: &Arc<Manifest>,
    params: &[Param],
) -> Result<ModelUpdate, ModelError> {
    let manifest = if check_layout(global_manifest, params).is_ok() {
        Arc::clone(global_manifest)
    } else {
        Arc::new(manifest_of(params)?)
    };
    ModelUpdate::from_tensors(
        client_id,
        round,
        num_samples,
        manifest,
        params.iter().map(|p| p.data.as_slice()),
    )
}

/// Loads the global model g into the detector's parameters (layout checked first).
pub fn load_global(global: &GlobalModel, params: &mut [Param]) -> Result<(), AdapterError> {
    check_layout(&global.manifest, params)?;
    global.manifest.unflatten_into(
        &global.params,
        params.iter_mut().map(|p| p.data.as_mut_slice()),
    )?;
    Ok(())
}

/// FedProx: adds μ(w − g) to every parameter's gradient. Call after backward, before the
/// optimiser step. Does not allocate.
pub fn add_proximal_grads(
    params: &mut [Param],
    global: &GlobalModel,
    mu: f32,
) -> Result<(), AdapterError> {
    check_layout(&global.manifest, params)?;
    for (i, p) in params.iter_mut().enumerate() {
        let g = &global.params[global.manifest.range(i)];
        add_proximal_grad(&mut p.grad, &p.data, g, mu)?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn param(name: &str, shape: &[usize], v: f32) -> Param {
        let n: usize = shape.iter().product();
        Param {
            name: name.into(),
            shape: shape.to_vec(),
            data: vec![v; n],
            grad: vec![0.0; n],
        }
    }

    #[test]
    fn params_round_trip_and_layout_is_checked() {
        let mut net = vec![
            param("conv.weight", &[2, 3], 1.0),
            param("conv.bias", &[2], 2.0),
        ];
        let g = global_from_params(&net).unwrap();
        assert_eq!(g.params, [1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 2.0, 2.0]);
        net[0].data[4] = 5.0;
        let u = update_from_params(1, 0, 9, &g.manifest, &net).unwrap();
        assert!(Arc::ptr_eq(&u.manifest, &g.manifest));
        assert_eq!(u.tensor("conv.weight").unwrap()[4], 5.0);
        load_global(&g, &mut net).unwrap();
        assert_eq!(net[0].data[4], 1.0);

        net[0].data[0] = 3.0;
        add_proximal_grads(&mut net, &g, 0.5).unwrap();
        assert_eq!(net[0].grad[0], 1.0);
        assert_eq!(net[1].grad[0], 0.0);

        let other = vec![
            param("conv.weight", &[3, 2], 1.0),
            param("conv.bias", &[2], 2.0),
        ];
        let u = update_from_params(1, 0, 9, &g.manifest, &other).unwrap();
        assert_ne!(*u.manifest, *g.manifest);
        let mut other = other;
        let e = load_global(&g, &mut other).unwrap_err();
        assert!(e.to_string().contains("conv.weight"), "{e}");
    }
}
