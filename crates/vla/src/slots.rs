//! The embedded model's thread scheduler: the requested slots of a call split into
//! contiguous batches, one per OS thread ([`slot_threads`]), each batch sharing its forward
//! passes; candle's own parallel loops off ([`configure_inference_threads`]).

/// Threads that run slots in parallel: `ADANAV_SLOT_THREADS` when set to a positive number,
/// otherwise the machine's available parallelism.
/// Read once per process (every model call asks).
pub fn slot_threads() -> usize {
    static THREADS: std::sync::OnceLock<usize> = std::sync::OnceLock::new();
    *THREADS.get_or_init(|| {
        std::env::var("ADANAV_SLOT_THREADS")
            .ok()
            .and_then(|v| v.parse::<usize>().ok())
            .filter(|&n| n > 0)
            .unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()))
    })
}

/// Splits the requested slots into [`slot_threads`] contiguous batches, runs `f` once per
/// batch on its own thread (so a batch's slots can share each forward pass) and returns the
/// outputs in request order; `f` returns one output per batch entry, in batch order. A slot
/// requested twice or out of range is an error of `call`.
pub(crate) fn run_slot_batches<S, T, O, F>(
    slots: &mut [S],
    requests: Vec<(usize, T)>,
    call: &'static str,
    f: F,
) -> adanav::Result<Vec<O>>
where
    S: Send,
    T: Send,
    O: Send,
    F: Fn(Vec<(&mut S, T)>) -> adanav::Result<Vec<O>> + Sync,
{
    let n = requests.len();
    let mut order: Vec<(usize, usize, T)> = requests
        .into_iter()
        .enumerate()
        .map(|(k, (slot, t))| (slot, k, t))
        .collect();
    order.sort_by_key(|o| o.0);
    if let Some(w) = order.windows(2).find(|w| w[0].0 == w[1].0) {
        return Err(adanav::CoreError::Request {
            call,
            problem: format!("slot {} was requested twice in one call", w[0].0),
        });
    }
    if let Some(o) = order.iter().find(|o| o.0 >= slots.len()) {
        return Err(adanav::CoreError::Request {
            call,
            problem: format!("no slot {} ({} slots are in use)", o.0, slots.len()),
        });
    }
    let mut work = Vec::with_capacity(n);
    let mut it = order.into_iter().peekable();
    for (i, s) in slots.iter_mut().enumerate() {
        if it.peek().is_some_and(|o| o.0 == i) {
            if let Some((_, k, t)) = it.next() {
                work.push((s, k, t));
            }
        }
    }
    let run = |chunk: Vec<(&mut S, usize, T)>| -> adanav::Result<Vec<(usize, O)>> {
        let (keys, batch): (Vec<usize>, Vec<(&mut S, T)>) =
            chunk.into_iter().map(|(s, k, t)| (k, (s, t))).unzip();
        let outs = f(batch)?;
        if outs.len() != keys.len() {
            return Err(adanav::CoreError::invariant(format!(
                "{call}: a request got no output"
            )));
        }
        Ok(keys.into_iter().zip(outs).collect())
    };
    // Contiguous chunks of slots on scoped OS threads; candle's own products stay on one
    // thread each (see `configure_inference_threads`), so the cores serve whole batches.
    let threads = slot_threads().min(work.len()).max(1);
    let per = work.len().div_ceil(threads);
    let mut chunks: Vec<Vec<(&mut S, usize, T)>> = Vec::with_capacity(threads);
    let mut rest = work.into_iter();
    for _ in 0..threads {
        chunks.push(rest.by_ref().take(per).collect());
    }
    let results: Vec<adanav::Result<Vec<(usize, O)>>> = if chunks.len() <= 1 {
        chunks.into_iter().map(run).collect()
    } else {
        std::thread::scope(|scope| {
            let mut chunks = chunks.into_iter();
            let first = chunks.next().unwrap_or_default();
            let handles: Vec<_> = chunks.map(|c| scope.spawn(|| run(c))).collect();
            let mut all = vec![run(first)];
            for h in handles {
                match h.join() {
                    Ok(r) => all.push(r),
                    Err(p) => std::panic::resume_unwind(p),
                }
            }
            all
        })
    };
    let mut outs: Vec<Option<O>> = (0..n).map(|_| None).collect();
    for r in results {
        for (k, o) in r? {
            outs[k] = Some(o);
        }
    }
    outs.into_iter()
        .map(|o| {
            o.ok_or_else(|| {
                adanav::CoreError::invariant(format!("{call}: a request got no output"))
            })
        })
        .collect()
}

/// Configures the process for in-process inference: everything on one thread (the global
/// rayon pool with one thread, and `RAYON_NUM_THREADS=1`, which candle reads on every
/// matrix product). At inference the tensors are tiny (one token at a time) and candle's
/// internal parallel loops cost more in thread wake-ups than they save: measured with
/// `adanav bench-model` on the 2-core reference machine, one thread gave 236 decisions/s at
/// batch 1 and 258 at batch 16, against 111 and 223 with a 2-thread pool. Parallelism
/// comes from whole slots on OS threads instead ([`slot_threads`]); inference code keeps
/// off the pool altogether (e.g. [`super::ops::softmax_last_dim_inference`]), since a
/// call into it from a slot thread waits on its one worker. Call it first thing in
/// `main`, before any other thread exists; a no-op after the first call.
pub fn configure_inference_threads() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // An error means a pool exists already (then its size stays).
        let _ = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build_global();
        std::env::set_var("RAYON_NUM_THREADS", "1");
    });
}

#[cfg(test)]
mod tests {
    use super::run_slot_batches;

    fn run(requests: Vec<(usize, u32)>) -> adanav::Result<Vec<u32>> {
        let mut slots = vec![0u32; 3];
        run_slot_batches(&mut slots, requests, "act", |batch| {
            Ok(batch.into_iter().map(|(s, t)| *s + t).collect())
        })
    }

    #[test]
    fn outputs_come_back_in_request_order() {
        assert_eq!(
            run(vec![(2, 20), (0, 1), (1, 10)]).unwrap(),
            vec![20, 1, 10]
        );
    }

    #[test]
    fn a_slot_named_twice_or_out_of_range_is_a_malformed_request_naming_it() {
        for (requests, want) in [
            (vec![(1, 0), (1, 0)], "slot 1 was requested twice"),
            (vec![(0, 0), (5, 0)], "no slot 5 (3 slots are in use)"),
        ] {
            let e = run(requests).unwrap_err();
            assert!(
                matches!(e, adanav::CoreError::Request { call: "act", .. }),
                "{e:?}"
            );
            assert!(e.to_string().contains(want), "{e}");
        }
    }
}
