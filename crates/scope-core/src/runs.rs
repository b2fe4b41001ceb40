//! Runs of one value along a row of an id plane (instance ids, triangle numbers): rendered
//! planes hold long runs, so the loops that count them look for a run's end block by block.

/// How many values from the start of `px` equal its first (0 for an empty slice): whole
/// blocks of 16 are compared at once (a loop the compiler vectorises), the tail one by one.
#[inline(always)] // into the callers' builds (some are compiled for AVX2 too)
pub fn run_length(px: &[u32]) -> usize {
    const BLOCK: usize = 16;
    let Some(&id) = px.first() else {
        return 0;
    };
    let mut n = 0;
    while n + BLOCK <= px.len() && px[n..n + BLOCK].iter().fold(true, |a, &x| a & (x == id)) {
        n += BLOCK;
    }
    while n < px.len() && px[n] == id {
        n += 1;
    }
    n
}

#[cfg(test)]
mod tests {
    use super::run_length;

    proptest::proptest! {
        /// The length of the leading run, as counting one by one finds it.
        #[test]
        fn run_length_is_the_leading_run(px in proptest::collection::vec(0u32..3, 0..80)) {
            let plainly = px.first().map_or(0, |&id| px.iter().take_while(|&&x| x == id).count());
            proptest::prop_assert_eq!(run_length(&px), plainly);
        }
    }
}
