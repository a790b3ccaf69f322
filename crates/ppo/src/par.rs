//! The crate's one parallel primitive and the gradient merge of split minibatches.

use crate::nn::{Mlp, Network};

/// Runs both closures, in parallel on rayon's pool with the `parallel` feature, else one after
/// the other. Callers make the results independent of which happened.
pub(crate) fn join<A, B, RA, RB>(a: A, b: B) -> (RA, RB)
where
    A: FnOnce() -> RA + Send,
    B: FnOnce() -> RB + Send,
    RA: Send,
    RB: Send,
{
    #[cfg(feature = "parallel")]
    {
        rayon::join(a, b)
    }
    #[cfg(not(feature = "parallel"))]
    {
        (a(), b())
    }
}

/// `main.grad ← wa·main.grad + wb·other.grad` (the mean gradient of two halves weighted by rows).
pub(crate) fn merge_grads(main: &mut Mlp, other: &Mlp, wa: f32, wb: f32) {
    let (_, g) = main.parameters_and_gradients();
    for (x, &y) in g.iter_mut().zip(other.grads()) {
        *x = wa * *x + wb * y;
    }
}
