//! The ONNX export run by an independent runtime (tract): the exported graph must give the
//! policy's own logits and greedy actions, for every activation, with and without observation
//! normalisation, for one and several branches, at any batch size.

use av_ppo::Policy;
use av_ppo::heads::ActionBranches;
use av_ppo::nn::{Activation, Mlp, Network};
use av_ppo::onnx::{ACTIONS_NAME, INPUT_NAME, LOGITS_NAME};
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

/// A [`Shape`] from its fields in order.
fn shape(
    obs_dim: usize,
    hidden: &'static [usize],
    activations: (Activation, Activation),
    branches: &'static [usize],
    normalize: bool,
) -> Shape {
    Shape {
        obs_dim,
        hidden,
        activations,
        branches,
        normalize,
    }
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
        "outputs `{LOGITS_NAME}` and `{ACTIONS_NAME}`"
    );
    let logits = outputs[0].to_array_view::<f32>().unwrap();
    let actions = outputs[1].to_array_view::<i64>().unwrap();
    (
        logits.iter().copied().collect(),
        actions.iter().copied().collect(),
    )
}

#[test]
fn an_onnx_runtime_reproduces_the_policys_logits_and_greedy_actions() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    use Activation::{Identity, Relu, Swish, Tanh};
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
            let branches = shape.branches.len();
            let mut greedy = vec![0usize; rows * branches];
            policy.act_greedy(&obs, &mut greedy).unwrap();
            // The same choice, except where the policy's own logits of the two choices are
            // within the logits' tolerance (a `tanh` output saturates to 1 at a slightly
            // different input in each implementation).
            let total: usize = shape.branches.iter().sum();
            let mut near_ties = 0;
            for row in 0..rows {
                let mut start = row * total;
                for (b, &size) in shape.branches.iter().enumerate() {
                    let z = &expected[start..start + size];
                    start += size;
                    let (own, onnx) = (greedy[row * branches + b], actions[row * branches + b]);
                    if onnx as usize == own {
                        continue;
                    }
                    near_ties += 1;
                    let gap = z[own] - z[onnx as usize];
                    assert!(
                        gap <= 1e-4 * z[own].abs().max(1.0),
                        "{activations:?}, row {row} branch {b}: ONNX chose {onnx} \
                         ({gap} below the policy's {own})"
                    );
                }
            }
            assert!(
                near_ties <= rows / 10,
                "{activations:?}: {near_ties} near ties"
            );
        }
    }
}

#[test]
fn the_onnx_model_names_its_interface_and_records_its_shape() {
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let shape = shape(
        6,
        &[8],
        (Activation::Swish, Activation::Identity),
        &[3, 2],
        true,
    );
    let policy = random_policy(&shape, &mut rng);
    let model = tract_onnx::onnx()
        .proto_model_for_read(&mut &policy.to_onnx()[..])
        .unwrap();
    let graph = model.graph.as_ref().unwrap();
    let names = |values: &[tract_onnx::pb::ValueInfoProto]| -> Vec<String> {
        values.iter().map(|v| v.name.clone()).collect()
    };
    assert_eq!(names(&graph.input), [INPUT_NAME]);
    assert_eq!(names(&graph.output), [LOGITS_NAME, ACTIONS_NAME]);
    assert_eq!(model.opset_import[0].version, av_ppo::onnx::OPSET);
    let properties: Vec<(String, String)> = model
        .metadata_props
        .iter()
        .map(|p| (p.key.clone(), p.value.clone()))
        .collect();
    assert!(properties.contains(&("obs_dim".into(), "6".into())));
    assert!(properties.contains(&("action_branches".into(), "3,2".into())));
}

#[test]
fn tied_logits_choose_the_first_action_as_the_policy_does() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    let shape = shape(
        4,
        &[8],
        (Activation::Swish, Activation::Identity),
        &[3, 4],
        false,
    );
    let policy = random_policy(&shape, &mut rng);
    // The output layer's weights and biases set to zero: every logit of every branch ties.
    let mut data = policy.actor().to_data();
    let output_params = 8 * 7 + 7;
    let start = data.params.len() - output_params;
    data.params[start..].fill(0.0);
    let mut tied = Policy::new(
        4,
        policy.branches().clone(),
        Mlp::from_data(data).unwrap(),
        None,
    )
    .unwrap();
    let obs: Vec<f32> = (0..5 * 4).map(|_| rng.random_range(-3.0f32..3.0)).collect();
    let (logits, actions) = tract_outputs(&tied.to_onnx(), &obs, 5, 4);
    assert!(logits.iter().all(|&z| z == 0.0), "{logits:?}");
    let mut greedy = vec![0usize; 5 * 2];
    tied.act_greedy(&obs, &mut greedy).unwrap();
    assert_eq!(greedy, [0; 10]);
    assert_eq!(actions, [0; 10]);
}
