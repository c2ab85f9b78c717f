//! Property tests of the bus decoders: weights and gradients messages as they arrive from the
//! network (random bytes, corrupted protobuf, wrong names, shapes and dtypes, truncated or extra
//! tensor data, NaN and infinities) and run stats. Each property runs `PROPTEST_CASES` cases
//! (proptest's default, 256, in the test suite; `scripts/fuzz.sh` runs many more). Nothing may
//! panic, every bad message is refused with the error that names its problem, and a refused
//! weights message leaves the model as it was.

use std::cell::RefCell;

use proptest::prelude::*;
use proptest::sample::Index;
use proptest::test_runner::{Config, TestCaseError, TestRunner};
use rally_agent::codec::{
    decode_gradients, encode_gradients, encode_weights, load_weights, CodecError, GradientsMeta,
};
use rally_agent::model::{ActorCritic, EncoderKind, HeadKind, ModelConfig};
use rally_agent::{Dtype, Gradients};
use rally_proto::bus;
use rally_proto::Message;
use tch::{Device, Tensor};

/// A small network, so that a case costs little: 36x36 images, an LSTM of 8.
fn small_config() -> ModelConfig {
    ModelConfig {
        image_width: 36,
        image_height: 36,
        lstm_size: 8,
        ..ModelConfig::new(EncoderKind::Mnih, HeadKind::Discrete)
    }
}

/// Runs `test` on `PROPTEST_CASES` values of `strategy` (a panic counts as a failure and is
/// shrunk like one) and prints how many ran.
fn run_property<S: Strategy>(
    name: &str,
    strategy: S,
    test: impl Fn(S::Value) -> Result<(), TestCaseError>,
) {
    let config = Config {
        // The cases are generated here, not read from a file: no regression files to keep.
        failure_persistence: None,
        ..Config::default()
    };
    let cases = config.cases;
    let mut runner = TestRunner::new(config);
    if let Err(failure) = runner.run(&strategy, test) {
        panic!("{name}: {failure}");
    }
    println!("fuzz {name}: {cases} cases passed");
}

fn snapshot(model: &ActorCritic) -> Vec<Tensor> {
    model.parameters().iter().map(|(_, t)| t.copy()).collect()
}

fn unchanged(model: &ActorCritic, before: &[Tensor]) -> bool {
    model
        .parameters()
        .iter()
        .zip(before)
        .all(|((_, t), b)| t.equal(b))
}

/// One thing wrong with a message's tensors (or its model id). One per case: two could cancel
/// out (a duplicate, then the duplicate dropped; bf16, then f32 again).
#[derive(Clone, Debug)]
enum Mutation {
    ModelId(String),
    Drop(Index),
    Duplicate(Index),
    Rename(Index, String),
    Shape(Index, Vec<i64>),
    Dtype(Index, i32),
    Truncate(Index, Index),
    Extend(Index, Vec<u8>),
    NonFinite(Index, Index, f32),
    /// Not a fault: messages need not be sorted.
    Reverse,
}

fn mutation() -> impl Strategy<Value = Mutation> {
    prop_oneof![
        ".{0,20}".prop_map(Mutation::ModelId),
        any::<Index>().prop_map(Mutation::Drop),
        any::<Index>().prop_map(Mutation::Duplicate),
        (any::<Index>(), "[a-z._]{0,16}").prop_map(|(i, n)| Mutation::Rename(i, n)),
        (
            any::<Index>(),
            proptest::collection::vec(prop_oneof![-2i64..300, any::<i64>()], 0..5)
        )
            .prop_map(|(i, s)| Mutation::Shape(i, s)),
        (any::<Index>(), prop_oneof![-1i32..5, any::<i32>()])
            .prop_map(|(i, d)| Mutation::Dtype(i, d)),
        (any::<Index>(), any::<Index>()).prop_map(|(i, at)| Mutation::Truncate(i, at)),
        (any::<Index>(), proptest::collection::vec(any::<u8>(), 1..9))
            .prop_map(|(i, b)| Mutation::Extend(i, b)),
        (
            any::<Index>(),
            any::<Index>(),
            prop_oneof![
                Just(f32::NAN),
                Just(f32::INFINITY),
                Just(f32::NEG_INFINITY),
                Just(f32::from_bits(0x7fc0_0001)),
                Just(f32::from_bits(0xff80_0000))
            ]
        )
            .prop_map(|(i, at, v)| Mutation::NonFinite(i, at, v)),
        Just(Mutation::Reverse),
    ]
}

/// Applies `m` to `tensors` (and `model_id`); returns false when the result is still valid.
fn apply(m: &Mutation, model_id: &mut String, tensors: &mut Vec<bus::Tensor>) -> bool {
    let n = tensors.len();
    match m {
        Mutation::ModelId(id) => {
            let changed = id != model_id;
            model_id.clone_from(id);
            changed
        }
        _ if n == 0 => false, // every tensor dropped already
        Mutation::Drop(i) => {
            tensors.remove(i.index(n));
            true
        }
        Mutation::Duplicate(i) => {
            let t = tensors[i.index(n)].clone();
            tensors.push(t);
            true
        }
        Mutation::Rename(i, name) => {
            let t = &mut tensors[i.index(n)];
            let changed = *name != t.name;
            t.name.clone_from(name);
            changed
        }
        Mutation::Shape(i, shape) => {
            let t = &mut tensors[i.index(n)];
            let changed = *shape != t.shape;
            t.shape.clone_from(shape);
            changed
        }
        Mutation::Dtype(i, dtype) => {
            let t = &mut tensors[i.index(n)];
            let changed = *dtype != t.dtype;
            t.dtype = *dtype;
            changed
        }
        Mutation::Truncate(i, at) => {
            let t = &mut tensors[i.index(n)];
            if t.data.is_empty() {
                return false;
            }
            let keep = at.index(t.data.len());
            t.data.truncate(keep);
            true
        }
        Mutation::Extend(i, extra) => {
            tensors[i.index(n)].data.extend(extra);
            true
        }
        Mutation::NonFinite(i, at, value) => {
            let t = &mut tensors[i.index(n)];
            if t.data.len() < 4 {
                return false;
            }
            let k = at.index(t.data.len() / 4);
            t.data[4 * k..4 * k + 4].copy_from_slice(&value.to_le_bytes());
            true
        }
        Mutation::Reverse => {
            tensors.reverse();
            false
        }
    }
}

/// Whether `err` is the refusal `m` calls for (some mutations can look like others: a renamed
/// tensor is also a missing one, an unknown dtype may be bf16 and so a size mismatch).
fn expected_refusal(m: &Mutation, err: &CodecError) -> bool {
    use CodecError as E;
    match m {
        Mutation::ModelId(_) => matches!(err, E::Model { .. }),
        Mutation::Drop(_) => matches!(err, E::Missing(_)),
        Mutation::Duplicate(_) => matches!(err, E::Duplicate(_)),
        Mutation::Rename(..) => matches!(err, E::Unexpected(_) | E::Duplicate(_) | E::Missing(_)),
        Mutation::Shape(..) => matches!(err, E::Shape { .. }),
        Mutation::Dtype(_, d) if *d == Dtype::Bf16 as i32 => matches!(err, E::DataSize { .. }),
        Mutation::Dtype(..) => matches!(err, E::Dtype { .. }),
        Mutation::Truncate(..) | Mutation::Extend(..) => matches!(err, E::DataSize { .. }),
        Mutation::NonFinite(..) => matches!(err, E::NonFinite { .. }),
        Mutation::Reverse => false,
    }
}

#[test]
fn weights_messages_with_one_fault_are_refused_and_change_nothing() {
    tch::manual_seed(3);
    let source = ActorCritic::new(&small_config(), Device::Cpu);
    let model = RefCell::new(ActorCritic::new(&small_config(), Device::Cpu));
    let before = snapshot(&model.borrow());
    let valid = encode_weights(&source, 5, 100, Dtype::F32);
    run_property(
        "weights with one fault",
        proptest::collection::vec(mutation(), 1..2),
        |mutations| {
            let mut msg = valid.clone();
            let mut faulty = Vec::new();
            for m in &mutations {
                if apply(m, &mut msg.model, &mut msg.tensors) {
                    faulty.push(m);
                }
            }
            let mut model = model.borrow_mut();
            match load_weights(&mut model, &msg) {
                Ok(()) => {
                    let changed = !unchanged(&model, &before);
                    // Put the model back for the next case first (also when this one fails).
                    tch::no_grad(|| {
                        for ((_, p), b) in model.parameters().iter().zip(&before) {
                            p.shallow_clone().copy_(b);
                        }
                    });
                    prop_assert!(faulty.is_empty(), "accepted despite {faulty:?}");
                    prop_assert!(changed, "a valid message changed nothing");
                }
                Err(err) => {
                    prop_assert!(!faulty.is_empty(), "refused a valid message: {err}");
                    prop_assert!(
                        faulty.iter().any(|m| expected_refusal(m, &err)),
                        "{faulty:?} refused as {err}"
                    );
                    prop_assert!(
                        unchanged(&model, &before),
                        "a refused message changed the model"
                    );
                }
            }
            Ok(())
        },
    );
}

#[test]
fn gradients_messages_with_one_fault_are_refused() {
    tch::manual_seed(4);
    let model = ActorCritic::new(&small_config(), Device::Cpu);
    let named = model
        .parameters()
        .iter()
        .map(|(n, t)| (n.clone(), t.ones_like()))
        .collect();
    let grads = Gradients::new(named).expect("unique names");
    let meta = GradientsMeta {
        model: model.id(),
        ..GradientsMeta::default()
    };
    let valid = encode_gradients(&grads, Dtype::F32, &meta);
    run_property(
        "gradients with one fault",
        proptest::collection::vec(mutation(), 1..2),
        |mutations| {
            let mut msg = valid.clone();
            let mut faulty = Vec::new();
            for m in &mutations {
                if apply(m, &mut msg.model, &mut msg.tensors) {
                    faulty.push(m);
                }
            }
            match decode_gradients(&model, &msg) {
                Ok(decoded) => {
                    prop_assert!(faulty.is_empty(), "accepted despite {faulty:?}");
                    prop_assert!(decoded.all_finite());
                    prop_assert_eq!(decoded.numel(), grads.numel());
                }
                Err(err) => {
                    prop_assert!(!faulty.is_empty(), "refused a valid message: {err}");
                    prop_assert!(
                        faulty.iter().any(|m| expected_refusal(m, &err)),
                        "{faulty:?} refused as {err}"
                    );
                }
            }
            Ok(())
        },
    );
}

/// The one non-finite value of a message is named with its tensor and index, in f32 and bf16.
#[test]
fn non_finite_values_are_found_where_they_are() {
    let model = ActorCritic::new(&small_config(), Device::Cpu);
    let valid_f32 = encode_weights(&model, 1, 1, Dtype::F32);
    let valid_bf16 = encode_weights(&model, 1, 1, Dtype::Bf16);
    run_property(
        "one non-finite value",
        (any::<Index>(), any::<Index>(), any::<bool>(), any::<bool>()),
        |(tensor, at, bf16, nan)| {
            let mut msg = if bf16 {
                valid_bf16.clone()
            } else {
                valid_f32.clone()
            };
            let i = tensor.index(msg.tensors.len());
            let t = &mut msg.tensors[i];
            let width = if bf16 { 2 } else { 4 };
            let k = at.index(t.data.len() / width);
            let bits: u32 = if nan { 0x7fc0_0000 } else { 0xff80_0000 };
            let bytes = bits.to_le_bytes();
            t.data[width * k..width * k + width].copy_from_slice(&bytes[4 - width..]);
            let name = t.name.clone();
            match decode_gradients(
                &model,
                &bus::Gradients {
                    model: msg.model.clone(),
                    tensors: msg.tensors.clone(),
                    ..Default::default()
                },
            ) {
                Err(CodecError::NonFinite {
                    name: got,
                    index,
                    value,
                }) => {
                    prop_assert_eq!(got, name);
                    prop_assert_eq!(index, k);
                    prop_assert!(!value.is_finite());
                }
                other => prop_assert!(false, "{:?}", other.map(|g| g.len())),
            }
            Ok(())
        },
    );
}

#[test]
fn random_and_corrupted_bytes_never_panic_the_decoders() {
    let source = ActorCritic::new(&small_config(), Device::Cpu);
    let model = RefCell::new(ActorCritic::new(&small_config(), Device::Cpu));
    let weights = encode_weights(&source, 1, 1, Dtype::Bf16).encode_to_vec();
    let bytes = prop_oneof![
        proptest::collection::vec(any::<u8>(), 0..512),
        // A real message with a few bytes overwritten, or cut short.
        (
            proptest::collection::vec((any::<Index>(), any::<u8>()), 1..8),
            proptest::option::of(any::<Index>())
        )
            .prop_map(move |(flips, cut)| {
                let mut bytes = weights.clone();
                for (at, value) in flips {
                    let i = at.index(bytes.len());
                    bytes[i] = value;
                }
                if let Some(cut) = cut {
                    let keep = cut.index(bytes.len());
                    bytes.truncate(keep);
                }
                bytes
            }),
    ];
    run_property(
        "weights, gradients and run stats from raw bytes",
        bytes,
        |bytes| {
            let mut model = model.borrow_mut();
            if let Ok(weights) = bus::Weights::decode(bytes.as_slice()) {
                if load_weights(&mut model, &weights).is_ok() {
                    // Only possible when the corruption hit tensor values and left them finite.
                    for (_, p) in model.parameters() {
                        prop_assert!(p.isfinite().all().int64_value(&[]) == 1);
                    }
                }
            }
            if let Ok(grads) = bus::Gradients::decode(bytes.as_slice()) {
                if let Ok(decoded) = decode_gradients(&model, &grads) {
                    prop_assert!(decoded.all_finite());
                }
            }
            // Run stats are plain protobuf: decoding either works or says why.
            let _ = bus::RunStats::decode(bytes.as_slice());
            Ok(())
        },
    );
}
