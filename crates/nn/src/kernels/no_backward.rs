//! Inference scopes: where no backward will follow, the ops keep nothing for one.

use std::cell::Cell;

thread_local! {
    /// Set inside [`no_backward`] on the calling thread.
    static NO_BACKWARD: Cell<bool> = const { Cell::new(false) };
}

/// Runs `f` as an inference pass: the [`conv_chain`](super::conv_chain) and [`mlp`](super::mlp)
/// ops built inside keep no intermediates for a backward (the results are the same). The
/// network's parameters are candle `Var`s, so every forward looks like one a gradient may
/// follow; without this scope each rollout step would store the networks' intermediates for a
/// backward that never comes. A backward through an op made inside still works: it recomputes
/// them.
pub fn no_backward<R>(f: impl FnOnce() -> R) -> R {
    struct Restore(bool);
    impl Drop for Restore {
        fn drop(&mut self) {
            NO_BACKWARD.with(|c| c.set(self.0));
        }
    }
    let _restore = Restore(NO_BACKWARD.with(|c| c.replace(true)));
    f()
}

/// Whether an op made now may see a backward: one of its arguments is `tracked` (a variable
/// or computed from one) and it is not made inside [`no_backward`].
pub(crate) fn backward_possible(tracked: bool) -> bool {
    tracked && !NO_BACKWARD.with(Cell::get)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_scope_ends_with_its_closure_even_on_a_panic() {
        assert!(backward_possible(true));
        assert!(!backward_possible(false));
        no_backward(|| {
            assert!(!backward_possible(true));
            no_backward(|| assert!(!backward_possible(true)));
            assert!(
                !backward_possible(true),
                "the inner scope's end keeps it set"
            );
        });
        assert!(backward_possible(true));
        let r = std::panic::catch_unwind(|| no_backward(|| panic!("inside")));
        assert!(r.is_err());
        assert!(backward_possible(true), "restored after a panic");
    }
}
