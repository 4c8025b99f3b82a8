//! The backends agree on a training step: from the same seed (parameters drawn on the CPU for
//! every backend), batch, noise and timesteps, the ndarray backend, which runs burn's own ops
//! as a GPU backend does, gives the losses and gradients that Flex gives with the trainer's
//! kernels (docs/gpu.md). The wgpu backend's own comparison is `tests/wgpu.rs`.

use crossway_test_support as support;

use burn::tensor::Device;
use crossway_train::model::ModelShape;
use crossway_train::train::compare::{compare, step_on, StepInputs};
use crossway_train::train::Config;

/// The tiny image model with Design A's decoder, on the synthetic batches' sizes.
fn tiny_shape() -> ModelShape {
    let cfg = Config::load(None, &support::tiny_image_model()).unwrap();
    let (unet, encoder) = cfg.core_configs(2, 2, support::FRAME).unwrap();
    ModelShape {
        unet,
        encoder,
        n_obs: 2,
        decoder: cfg.decoder.clone(),
    }
}

#[cfg(feature = "ndarray")]
#[test]
fn flex_and_ndarray_steps_agree() {
    let shape = tiny_shape();
    let inputs = StepInputs::synthetic(&shape, 4, support::FRAME, 3);
    let flex = step_on(&shape, &inputs, 0, &Device::flex().autodiff()).unwrap();
    #[allow(deprecated)]
    let ndarray = step_on(&shape, &inputs, 0, &Device::ndarray().autodiff()).unwrap();
    let c = compare(&flex, &ndarray).unwrap();
    println!("flex against ndarray, {}", c.report());
    assert_eq!(
        c.losses.len(),
        4,
        "total, diffusion and both reconstructions: {c:?}"
    );
    c.within(1e-4).unwrap();
}

#[test]
fn a_changed_gradient_is_named() {
    let shape = tiny_shape();
    let inputs = StepInputs::synthetic(&shape, 2, support::FRAME, 4);
    let device = Device::flex().autodiff();
    let a = step_on(&shape, &inputs, 0, &device).unwrap();
    let mut b = step_on(&shape, &inputs, 0, &device).unwrap();
    let same = compare(&a, &b).unwrap();
    assert!(same.same_start && same.worst_gradient == 0.0, "{same:?}");
    same.within(0.0).unwrap();
    // One gradient value moved by 1% of its tensor's scale: that parameter is reported.
    let i = 5;
    let g = b.gradients[i].as_mut().expect("parameter 5 has a gradient");
    let scale = g.iter().fold(0f32, |m, x| m.max(x.abs()));
    g[0] += 0.01 * scale;
    let c = compare(&a, &b).unwrap();
    assert_eq!(c.worst_parameter, i);
    assert!((c.worst_gradient - 0.01).abs() < 1e-3, "{c:?}");
    let err = c.within(1e-4).unwrap_err().to_string();
    assert!(err.contains("parameter 5"), "{err}");
    // Another seed: different initial parameters, refused as such.
    let other = step_on(&shape, &inputs, 1, &device).unwrap();
    let err = compare(&a, &other)
        .unwrap()
        .within(1.0)
        .unwrap_err()
        .to_string();
    assert!(err.contains("different parameters"), "{err}");
}
