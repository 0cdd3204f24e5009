//! A model file mutated at random (bit flips, byte overwrites, truncations, insertions,
//! deletions) is either byte-identical to the original or refused with a typed error: never a
//! panic, never a silently different model.

use koopman_edmd::{KoopmanModel, ModelSpec, Observable};
use rand::{RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::panic::{AssertUnwindSafe, catch_unwind};
use tracking_core::{Dataset, Run};

/// Mutated copies tried.
const MUTATIONS: usize = 12_000;

/// A fitted model of a 2-state linear system with a polynomial observable (a few hundred
/// bytes of matrices and a JSON description).
fn model_bytes() -> Vec<u8> {
    let runs = (0..4)
        .map(|run| {
            let mut outputs = vec![vec![0.2 * run as f64 - 0.3, 0.1]];
            let mut inputs = Vec::new();
            for k in 0..50 {
                let u = ((k * 5 + run * 7) % 13) as f64 / 13.0 - 0.5;
                let y = outputs[k].clone();
                inputs.push(vec![u]);
                outputs.push(vec![0.9 * y[0] + 0.1 * u, 0.1 * y[0] + 0.7 * y[1]]);
            }
            Run {
                dt: 0.05,
                outputs,
                inputs,
            }
        })
        .collect();
    let spec = ModelSpec::with_observables(vec![Observable::Output]);
    let model = KoopmanModel::fit(&Dataset { runs }, &spec).expect("fit");
    model.to_bytes().expect("encode")
}

fn mutate(original: &[u8], rng: &mut ChaCha8Rng) -> Vec<u8> {
    let mut bytes = original.to_vec();
    // One to three edits of one kind each, anywhere, so header, length field, checksum and
    // payload are all hit.
    for _ in 0..rng.random_range(1..=3usize) {
        let len = bytes.len();
        match rng.random_range(0..5u32) {
            0 if len > 0 => {
                let at = rng.random_range(0..len);
                bytes[at] ^= 1 << rng.random_range(0..8u32);
            }
            1 if len > 0 => {
                let at = rng.random_range(0..len);
                bytes[at] = rng.random::<u8>();
            }
            2 => bytes.truncate(rng.random_range(0..=len)),
            3 => {
                let at = rng.random_range(0..=len);
                let count = rng.random_range(1..=16usize);
                let inserted: Vec<u8> = (0..count).map(|_| rng.random::<u8>()).collect();
                bytes.splice(at..at, inserted);
            }
            _ if len > 0 => {
                let at = rng.random_range(0..len);
                let end = (at + rng.random_range(1..=16usize)).min(len);
                bytes.drain(at..end);
            }
            _ => {}
        }
    }
    bytes
}

#[test]
fn mutated_model_files_never_panic_and_are_never_accepted() {
    let original = model_bytes();
    assert!(KoopmanModel::from_bytes(&original).is_ok());
    let mut rng = ChaCha8Rng::seed_from_u64(0x6d6f_6465_6c66);
    let (mut panics, mut accepted, mut identical) = (0usize, Vec::new(), 0usize);
    for trial in 0..MUTATIONS {
        let mutated = mutate(&original, &mut rng);
        if mutated == original {
            identical += 1;
            continue;
        }
        match catch_unwind(AssertUnwindSafe(|| KoopmanModel::from_bytes(&mutated))) {
            Err(_) => panics += 1,
            Ok(Ok(_)) => accepted.push(trial),
            Ok(Err(_)) => {}
        }
    }
    assert_eq!(panics, 0, "panics on mutated files");
    assert!(
        accepted.is_empty(),
        "corrupted files accepted: trials {accepted:?}"
    );
    // Almost every mutation changes the file; at least 10,000 distinct corruptions were tried.
    assert!(
        MUTATIONS - identical >= 10_000,
        "{identical} identical copies"
    );
}
