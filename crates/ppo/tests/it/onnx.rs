//! The ONNX export run by an independent runtime (tract): the exported graph must give the
//! policy's own logits and greedy actions, for every activation, with and without observation
//! normalisation, for one and several branches, at any batch size.

use av_ppo::Policy;
use av_ppo::heads::ActionBranches;
use av_ppo::nn::{Activation, Mlp, Network};
use av_ppo::onnx::{ONNX_ACTIONS, ONNX_INPUT, ONNX_LOGITS};
use av_ppo::policy::ObsNormalizer;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use tract_onnx::prelude::*;

/// What [`random_policy`] builds.
struct Shape {
    obs_dim: usize,
    hidden: &'static [usize],
    /// Hidden layers', then the output layer's.
    activations: (Activation, Activation),
    branches: &'static [usize],
    normalize: bool,
}

/// A policy with random weights *and biases* (a fresh network's biases are zero) and, if asked,
/// a normaliser fitted to observations of mean 2 and a spread that grows with the input's index.
fn random_policy(shape: &Shape, rng: &mut ChaCha8Rng) -> Policy {
    let obs_dim = shape.obs_dim;
    let branches = ActionBranches::new(shape.branches.to_vec()).unwrap();
    let mut sizes = vec![obs_dim];
    sizes.extend_from_slice(shape.hidden);
    sizes.push(branches.total());
    let (hidden, output) = shape.activations;
    let mlp = Mlp::new(&sizes, hidden, output, 1.0, rng).unwrap();
    let mut data = mlp.to_data();
    for p in &mut data.params {
        *p += rng.random_range(-0.3..0.3);
    }
    let actor = Mlp::from_data(data).unwrap();
    let normalizer = shape.normalize.then(|| {
        let mut n = ObsNormalizer::new(obs_dim);
        let rows: Vec<f32> = (0..256 * obs_dim)
            .map(|i| 2.0 + 3.0 * rng.random_range(-1.0f32..1.0) * (1 + i % obs_dim) as f32)
            .collect();
        n.update(&rows);
        n
    });
    Policy::new(obs_dim, branches, actor, normalizer).unwrap()
}

/// The policy's own logits for `rows` observations.
fn own_logits(policy: &Policy, obs: &[f32], rows: usize) -> Vec<f32> {
    let mut normalized = vec![0.0; obs.len()];
    policy.normalize_into(obs, &mut normalized);
    policy.actor().clone().forward(&normalized, rows).to_vec()
}

/// Logits and actions that tract computes from the exported model.
fn tract_outputs(model: &[u8], obs: &[f32], rows: usize, obs_dim: usize) -> (Vec<f32>, Vec<i64>) {
    let plan = tract_onnx::onnx()
        .model_for_read(&mut &model[..])
        .unwrap()
        .into_optimized()
        .unwrap()
        .into_runnable()
        .unwrap();
    let input = Tensor::from_shape(&[rows, obs_dim], obs).unwrap();
    let outputs = plan.run(tvec!(input.into())).unwrap();
    assert_eq!(
        outputs.len(),
        2,
        "outputs `{ONNX_LOGITS}` and `{ONNX_ACTIONS}`"
    );
    let logits = outputs[0].to_plain_array_view::<f32>().unwrap();
    let actions = outputs[1].to_plain_array_view::<i64>().unwrap();
    (
        logits.iter().copied().collect(),
        actions.iter().copied().collect(),
    )
}

#[test]
fn an_onnx_runtime_reproduces_the_policys_logits_and_greedy_actions() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    use Activation::{Identity, Relu, Swish, Tanh};
    let shape = |obs_dim, hidden, activations, branches, normalize| Shape {
        obs_dim,
        hidden,
        activations,
        branches,
        normalize,
    };
    let shapes = [
        // The studies' policy: 3 × 128 Swish, two branches of three, normalised.
        shape(28, &[128, 128, 128], (Swish, Identity), &[3, 3], true),
        shape(5, &[16, 8], (Relu, Identity), &[5], false),
        shape(7, &[32], (Tanh, Identity), &[2, 4, 3], true),
        // An activation on the output layer too.
        shape(4, &[12], (Relu, Tanh), &[3, 2], false),
        shape(3, &[9, 9], (Identity, Swish), &[4], true),
    ];
    for shape in &shapes {
        let (obs_dim, activations) = (shape.obs_dim, shape.activations);
        let mut policy = random_policy(shape, &mut rng);
        let model = policy.to_onnx();
        // One row, and a batch whose observations reach past the normaliser's ±5 clip.
        for rows in [1, 37] {
            let obs: Vec<f32> = (0..rows * obs_dim)
                .map(|_| rng.random_range(-40.0f32..40.0))
                .collect();
            let (logits, actions) = tract_outputs(&model, &obs, rows, obs_dim);
            let expected = own_logits(&policy, &obs, rows);
            assert_eq!(logits.len(), expected.len());
            for (i, (&got, &want)) in logits.iter().zip(&expected).enumerate() {
                assert!(
                    (got - want).abs() <= 1e-4 * want.abs().max(1.0),
                    "{activations:?}, logit {i}: ONNX {got} against {want}"
                );
            }
            let mut greedy = vec![0usize; rows * shape.branches.len()];
            policy.act_greedy(&obs, &mut greedy).unwrap();
            let greedy: Vec<i64> = greedy.iter().map(|&a| a as i64).collect();
            assert_eq!(actions, greedy, "{activations:?}, {rows} rows");
        }
    }
}

#[test]
fn the_onnx_model_names_its_interface_and_records_its_shape() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let shape = Shape {
        obs_dim: 6,
        hidden: &[8],
        activations: (Activation::Swish, Activation::Identity),
        branches: &[3, 2],
        normalize: true,
    };
    let policy = random_policy(&shape, &mut rng);
    let model = tract_onnx::onnx()
        .proto_model_for_read(&mut &policy.to_onnx()[..])
        .unwrap();
    let graph = model.graph.as_ref().unwrap();
    let names = |values: &[tract_onnx::pb::ValueInfoProto]| -> Vec<String> {
        values.iter().map(|v| v.name.clone()).collect()
    };
    assert_eq!(names(&graph.input), [ONNX_INPUT]);
    assert_eq!(names(&graph.output), [ONNX_LOGITS, ONNX_ACTIONS]);
    assert_eq!(model.opset_import[0].version, av_ppo::onnx::ONNX_OPSET);
    let properties: Vec<(String, String)> = model
        .metadata_props
        .iter()
        .map(|p| (p.key.clone(), p.value.clone()))
        .collect();
    assert!(properties.contains(&("obs_dim".into(), "6".into())));
    assert!(properties.contains(&("action_branches".into(), "3,2".into())));
}
