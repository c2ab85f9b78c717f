//! libtorch is linked, found at run time (rpath) and computes: a tiny network's forward and
//! backward pass against values worked out by hand.

use tch::nn::{self, Module, OptimizerConfig};
use tch::{Device, Kind, Tensor};

#[test]
fn tiny_network_forward_backward_by_hand() {
    // y = w2 . relu(W1 x + b1) + b2 with x = (1, 2),
    // W1 = [[1, -1], [0.5, 0.5]], b1 = (0, -1), w2 = (2, -3), b2 = 0.5.
    let vs = nn::VarStore::new(Device::Cpu);
    let l1 = nn::linear(vs.root() / "l1", 2, 2, Default::default());
    let l2 = nn::linear(vs.root() / "l2", 2, 1, Default::default());
    tch::no_grad(|| {
        l1.ws
            .shallow_clone()
            .copy_(&Tensor::from_slice(&[1.0f32, -1.0, 0.5, 0.5]).reshape([2, 2]));
        l1.bs
            .as_ref()
            .unwrap()
            .shallow_clone()
            .copy_(&Tensor::from_slice(&[0.0f32, -1.0]));
        l2.ws
            .shallow_clone()
            .copy_(&Tensor::from_slice(&[2.0f32, -3.0]).reshape([1, 2]));
        l2.bs
            .as_ref()
            .unwrap()
            .shallow_clone()
            .copy_(&Tensor::from_slice(&[0.5f32]));
    });
    let x = Tensor::from_slice(&[1.0f32, 2.0]).reshape([1, 2]);
    // Hidden pre-activations: (1 - 2 + 0, 0.5 + 1 - 1) = (-1, 0.5); after relu (0, 0.5).
    // y = 2 * 0 - 3 * 0.5 + 0.5 = -1; loss = y^2 = 1.
    let y = l2.forward(&l1.forward(&x).relu());
    let loss = y.square().sum(Kind::Float);
    assert!((loss.double_value(&[]) - 1.0).abs() < 1e-6);
    loss.backward();
    // dloss/dy = 2y = -2. d/dw2 = -2 * h = (0, -1). d/db2 = -2.
    // d/dh = -2 * w2 = (-4, 6); only the second unit is active: d/dW1[1] = 6 * x = (6, 12),
    // d/db1 = (0, 6); the first row gets nothing.
    let g = |t: &Tensor| Vec::<f32>::try_from(t.grad().flatten(0, -1)).unwrap();
    assert_eq!(g(&l2.ws), vec![0.0, -1.0]);
    assert_eq!(g(l2.bs.as_ref().unwrap()), vec![-2.0]);
    assert_eq!(g(&l1.ws), vec![0.0, 0.0, 6.0, 12.0]);
    assert_eq!(g(l1.bs.as_ref().unwrap()), vec![0.0, 6.0]);

    // One plain SGD step of 0.1 moves W1[1][1] from 0.5 to 0.5 - 1.2.
    let mut sgd = nn::Sgd::default().build(&vs, 0.1).unwrap();
    sgd.step();
    let w = l1.ws.double_value(&[1, 1]);
    assert!((w - (0.5 - 1.2)).abs() < 1e-6, "{w}");
}

#[test]
fn libtorch_version_and_threads() {
    // The build links the PyTorch that tch 0.24 was made for.
    tch::set_num_threads(1);
    assert_eq!(tch::get_num_threads(), 1);
    let t = Tensor::arange(6, (Kind::Float, Device::Cpu)).reshape([2, 3]);
    assert_eq!(t.sum(Kind::Float).double_value(&[]), 15.0);
}
