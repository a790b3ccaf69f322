//! Choosing the two racing policies together, by racing them against each other.
//!
//! Each car's validation ([`validate_alone`](crate::racing_support::validate_alone)) drives it
//! alone, so it says nothing of how two policies behave side by side: the pair of each car's own
//! best can collide six times as often as another pair of the same run's clean policies (seed
//! 0 of the seven-level runs, 100 sampled races: 0.0715 collisions per lap with the per-car
//! bests, 0.0105 with car 0's last policy and car 1's best; examples/EXPERIMENTS.md). A pair's collisions in one series of
//! sampled races also predict its collisions in another series of other seeds closely. So `train`
//! keeps every clean validated policy as a candidate, races every pair of candidates in a short
//! series of head-to-head races ([`choose_pair`]), races the best few pairs in a longer series of
//! fresh seeds, and keeps the pair that ranks first there ([`SeriesScore::rank`]).
//!
//! Races alternate the grid: even races put car 0 on pole, odd ones car 1, and a pair ranks by
//! its chance of meeting the target from both orders. They run as `race` deploys, on the exact
//! twin without training's extensions. The series' seeds are their own: no validation, default
//! race or documented series uses them.

use std::cmp::Ordering;
use std::sync::Arc;

use av_marl::{RacingConfig, RacingEnv};
use av_ppo::Policy;
use av_scenario::Track;
use rayon::prelude::*;
use serde_json::json;

use crate::CliError;
use crate::racing_support::{
    BOOTSTRAP_RESAMPLES, DeployOptions, bootstrap_sums, collisions_per_lap_interval, deploy,
    four_decimals, meets_race_target, within_collision_target,
};

/// Laps of every race of a pair's series: the study's head-to-head races.
pub const PAIR_RACE_LAPS: usize = 10;

/// Pairs that race the longer series after the screening one.
pub const FINALISTS: usize = 4;

/// How many times as many races the finalists' series has as the screening one.
pub const FINAL_SERIES_FACTOR: usize = 5;

/// Screening races per pair at most (so that the final series' seeds stay clear of the
/// screening's).
pub const MAX_PAIR_RACES: usize = 1000;

/// Candidates per car at most: its best-scoring clean validations, so that the screening races
/// at most 64 pairs.
pub const MAX_CANDIDATES: usize = 8;

/// Seed of the screening series' first race (the others follow it).
const SCREENING_SEED: u64 = 0x9a12_0000;

/// Seed of the finalists' series' first race.
const FINAL_SEED: u64 = 0x9a12_8000;

/// Seed of the bootstraps of a series.
const BOOTSTRAP_SEED: u64 = 0xb007;

/// Races per grid order of the series whose chance of meeting the target a pair ranks by: the
/// documented series' 100 sampled races with either car on pole (examples/README.md).
pub const PREDICTED_SERIES_RACES: usize = 100;

/// The grid orders a series alternates: either car on pole.
const GRID_ORDERS: usize = 2;

/// The outcome of one pair's series of sampled head-to-head races.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SeriesScore {
    /// Races in the series.
    pub races: usize,
    /// Collisions of both cars over the series.
    pub collisions: usize,
    /// Laps both cars completed over the series.
    pub laps_driven: usize,
    /// Overtakes over the series.
    pub overtakes: usize,
    /// Races with at least one overtake.
    pub races_with_an_overtake: usize,
    /// Races that meet the study's target on their own (no collision and an overtake, in 10 laps).
    pub races_meeting_target: usize,
    /// The upper end of the 95 % bootstrap interval of collisions per lap, over races
    /// ([`collisions_per_lap_interval`]).
    pub collisions_per_lap_upper: f64,
    /// An estimate of the chance that another series of these policies, of
    /// [`PREDICTED_SERIES_RACES`] races from either grid order, meets the study's target from
    /// both: the product, over the two orders, of that order's chance of collisions within the
    /// target (a bootstrap of its races) and of an overtake (a Jeffreys posterior of its races
    /// with one). Rounded to four decimals, as `pair_selection.json` shows it: chances closer
    /// than that tie, and [`rank`](Self::rank) orders them by what comes next.
    pub chance_of_meeting_target: f64,
}

impl SeriesScore {
    /// From `(collisions, laps driven, overtakes)` per race, the races alternating the grid as
    /// [`race_series`]'s do: car 0 on pole in the even ones, car 1 in the odd ones.
    pub fn from_races(races: &[(usize, usize, usize)]) -> Self {
        let per_race: Vec<(usize, usize)> = races.iter().map(|&(c, l, _)| (c, l)).collect();
        Self {
            races: races.len(),
            collisions: races.iter().map(|r| r.0).sum(),
            laps_driven: races.iter().map(|r| r.1).sum(),
            overtakes: races.iter().map(|r| r.2).sum(),
            races_with_an_overtake: races.iter().filter(|r| r.2 > 0).count(),
            races_meeting_target: races
                .iter()
                .filter(|&&(c, l, o)| meets_race_target(c, l, o))
                .count(),
            collisions_per_lap_upper: collisions_per_lap_interval(&per_race, BOOTSTRAP_SEED)
                .map_or(f64::INFINITY, |[_, high]| high),
            chance_of_meeting_target: four_decimals(
                (0..GRID_ORDERS)
                    .map(|order| {
                        let of_order: Vec<_> = races
                            .iter()
                            .copied()
                            .skip(order)
                            .step_by(GRID_ORDERS)
                            .collect();
                        chance_of_meeting_target(&of_order)
                    })
                    .product(),
            ),
        }
    }

    /// Collisions per lap driven (infinite without a lap).
    pub fn collisions_per_lap(&self) -> f64 {
        if self.laps_driven == 0 {
            f64::INFINITY
        } else {
            self.collisions as f64 / self.laps_driven as f64
        }
    }

    /// Whether the series meets the study's head-to-head target: collisions in at most 5 % of
    /// the laps and at least one overtake.
    pub fn meets_target(&self) -> bool {
        meets_race_target(self.collisions, self.laps_driven, self.overtakes)
    }

    /// How `self` ranks against `other` (`Less`: ahead): the greater chance of meeting the
    /// target (to four decimals), then the more races meeting it on their own (a clean race
    /// with a pass, which rewards safety and passing at once; it orders the pairs whose chance
    /// rounds to the same value, such as the many at 0 that collide far above the target),
    /// then the fewer collisions per lap.
    pub fn rank(&self, other: &Self) -> Ordering {
        other
            .chance_of_meeting_target
            .total_cmp(&self.chance_of_meeting_target)
            .then(other.races_meeting_target.cmp(&self.races_meeting_target))
            .then(
                self.collisions_per_lap()
                    .total_cmp(&other.collisions_per_lap()),
            )
    }

    /// As JSON (`train.json`'s `pair_selection`).
    pub fn to_json(&self) -> serde_json::Value {
        json!({
            "races": self.races,
            "collisions": self.collisions,
            "laps_driven": self.laps_driven,
            "collisions_per_lap": self.collisions_per_lap().is_finite().then(|| four_decimals(self.collisions_per_lap())),
            "collisions_per_lap_95_upper": self.collisions_per_lap_upper.is_finite().then(|| four_decimals(self.collisions_per_lap_upper)),
            "overtakes": self.overtakes,
            "races_with_an_overtake": self.races_with_an_overtake,
            "races_meeting_target": self.races_meeting_target,
            "meets_target": self.meets_target(),
            "chance_of_meeting_target": four_decimals(self.chance_of_meeting_target),
        })
    }
}

/// An estimate of the chance that a series of [`PREDICTED_SERIES_RACES`] more races from one
/// grid order meets the study's target, from that order's `races` (collisions, laps driven,
/// overtakes); 0 without races. The product of two chances, taken as independent:
/// - collisions within the target: the share of [`BOOTSTRAP_RESAMPLES`] draws of `races.len()`
///   races with replacement whose collisions are within 5 % of their laps
///   ([`within_collision_target`]). The race is the unit, since collisions cluster in races
///   (as in [`collisions_per_lap_interval`]). Seeded: the same races give the same share. The
///   draws are as long as the series raced, not [`PREDICTED_SERIES_RACES`]: their spread is
///   that of the collision rate's estimate, which is wider than a longer series' own, so a pair
///   near the bound scores lower than it would with the rate known.
/// - an overtake in one race at least ([`chance_of_a_pass`]). Resampling cannot estimate it: a
///   short series without a pass would give 0 whatever its collisions, and one with a pass in
///   one race of ten would take that share as known and judge only ten races (1 − 0.9¹⁰, 0.65,
///   where 100 races give 0.97).
fn chance_of_meeting_target(races: &[(usize, usize, usize)]) -> f64 {
    let within = bootstrap_sums(races, BOOTSTRAP_SEED)
        .filter(|&(c, l, _)| within_collision_target(c, l))
        .count();
    let passing = races.iter().filter(|r| r.2 > 0).count();
    within as f64 / BOOTSTRAP_RESAMPLES as f64
        * chance_of_a_pass(passing, races.len(), PREDICTED_SERIES_RACES)
}

/// The chance that at least one of `future` races has an overtake, after `passing` of `raced`
/// races had one: 1 − E[(1 − p)^future] for the share p of races with an overtake, under its
/// posterior from the Jeffreys prior Beta(½, ½), Beta(a = passing + ½, b = raced − passing + ½),
/// whose moment is E[(1 − p)^n] = Π_{j < n} (b + j) / (a + b + j). So 0 passes in 10 races give
/// 0.695 for 100 races, 1 pass 0.974, and 0 in 50 give 0.422.
fn chance_of_a_pass(passing: usize, raced: usize, future: usize) -> f64 {
    debug_assert!(passing <= raced, "{passing} races with a pass of {raced}");
    let a = passing as f64 + 0.5;
    let b = raced.saturating_sub(passing) as f64 + 0.5;
    let none: f64 = (0..future)
        .map(|j| (b + j as f64) / (a + b + j as f64))
        .product();
    1.0 - none
}

/// Races `policies` (one per car) head to head in `races` sampled races of `laps` laps from
/// seeds `first_seed`, `first_seed + 1`, ..., car 0 on pole in even races and car 1 in odd
/// ones, with a time cap of 30 s per lap, as the validation's. `race` is the deployed race (as
/// the `racing race` command builds it, with the run's observations and actions and none of
/// training's extensions: no shuffled grid, top-speed governor, restarts ahead or rewinds, an
/// exact sensor); the series sets only the pole and the time limit.
///
/// # Errors
/// A [`CliError`] if the environment refuses `race` or a policy does not fit it.
pub fn race_series(
    track: &Arc<Track>,
    race: &RacingConfig,
    mut policies: Vec<Policy>,
    races: usize,
    laps: usize,
    first_seed: u64,
) -> Result<SeriesScore, CliError> {
    let max_time = 30.0 * laps as f64;
    let mut envs = (0..GRID_ORDERS)
        .map(|pole| {
            RacingEnv::with_track(
                RacingConfig {
                    time_limit_s: max_time + 10.0,
                    pole,
                    ..race.clone()
                },
                track.clone(),
            )
            .map_err(CliError::new)
        })
        .collect::<Result<Vec<_>, _>>()?;
    let options = DeployOptions {
        sample: true,
        record_poses: false,
    };
    let mut outcomes = Vec::with_capacity(races);
    for i in 0..races {
        let env = &mut envs[i % GRID_ORDERS];
        let seed = first_seed.wrapping_add(i as u64);
        let result = deploy(env, &mut policies, laps, max_time, seed, options)?;
        let (collisions, laps_driven) = result.collisions_and_laps();
        outcomes.push((collisions, laps_driven, result.overtake_log.len()));
    }
    Ok(SeriesScore::from_races(&outcomes))
}

/// One pair of candidates and its series.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PairResult {
    /// Index of each car's candidate in [`choose_pair`]'s `candidates`.
    pub candidates: [usize; 2],
    /// The series.
    pub score: SeriesScore,
}

/// What [`choose_pair`] raced and chose.
#[derive(Debug, Clone, PartialEq)]
pub struct PairChoice {
    /// Every pair's screening series, ranked (empty when there were at most [`FINALISTS`] pairs,
    /// which go straight to the final series).
    pub screening: Vec<PairResult>,
    /// The finalists' series, ranked; the first is the pair chosen (empty when each car had one
    /// candidate: there was nothing to choose).
    pub finals: Vec<PairResult>,
    /// Index of each car's chosen candidate.
    pub chosen: [usize; 2],
}

/// Races every pair of `candidates` (car 0's, car 1's) in `races` sampled races of
/// [`PAIR_RACE_LAPS`] laps, the [`FINALISTS`] best of them ([`SeriesScore::rank`]) again in
/// `races` × [`FINAL_SERIES_FACTOR`] races of other seeds, and chooses the pair that ranks first
/// in that second series (the screening's ranks carry its winners' luck, the fresh series does
/// not). Pairs race on `threads` threads (0: one per core); the choice does not depend on how
/// many.
///
/// # Errors
/// A [`CliError`] if a car has no candidate, `races` is 0 or above [`MAX_PAIR_RACES`], or a
/// race fails.
pub fn choose_pair(
    track: &Arc<Track>,
    race: &RacingConfig,
    candidates: [&[Policy]; 2],
    races: usize,
    threads: usize,
) -> Result<PairChoice, CliError> {
    if candidates.iter().any(|c| c.is_empty()) || !(1..=MAX_PAIR_RACES).contains(&races) {
        return Err(CliError(format!(
            "choosing a pair needs a candidate per car and 1 to {MAX_PAIR_RACES} races per pair"
        )));
    }
    let pairs: Vec<[usize; 2]> = (0..candidates[0].len())
        .flat_map(|i| (0..candidates[1].len()).map(move |j| [i, j]))
        .collect();
    if pairs.len() == 1 {
        return Ok(PairChoice {
            screening: Vec::new(),
            finals: Vec::new(),
            chosen: [0, 0],
        });
    }
    let series_of = |pairs: &[[usize; 2]], races: usize, seed: u64| {
        race_pairs(track, race, candidates, pairs, races, seed, threads)
    };
    let (screening, finalists) = if pairs.len() <= FINALISTS {
        (Vec::new(), pairs)
    } else {
        let screening = series_of(&pairs, races, SCREENING_SEED)?;
        let finalists = screening
            .iter()
            .take(FINALISTS)
            .map(|r| r.candidates)
            .collect::<Vec<_>>();
        (screening, finalists)
    };
    let finals = series_of(&finalists, races * FINAL_SERIES_FACTOR, FINAL_SEED)?;
    Ok(PairChoice {
        chosen: finals[0].candidates,
        screening,
        finals,
    })
}

/// Races each of `pairs` in a series from `seed` on `threads` threads (0: one per core, as
/// `av_marl::VecRunner`), ranked best first (ties keep the order of `pairs`).
fn race_pairs(
    track: &Arc<Track>,
    race: &RacingConfig,
    candidates: [&[Policy]; 2],
    pairs: &[[usize; 2]],
    races: usize,
    seed: u64,
    threads: usize,
) -> Result<Vec<PairResult>, CliError> {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .map_err(|e| {
            CliError(format!(
                "cannot start {threads} pair-selection threads: {e}"
            ))
        })?;
    let mut results = pool.install(|| {
        pairs
            .par_iter()
            .map(|&pair| {
                let policies = vec![
                    candidates[0][pair[0]].clone(),
                    candidates[1][pair[1]].clone(),
                ];
                let score = race_series(track, race, policies, races, PAIR_RACE_LAPS, seed)?;
                Ok(PairResult {
                    candidates: pair,
                    score,
                })
            })
            .collect::<Result<Vec<_>, CliError>>()
    })?;
    results.sort_by(|a, b| a.score.rank(&b.score));
    Ok(results)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::racing_support::{constant_policy, load_track};
    use av_marl::ParallelEnv;

    /// A series of `n` 10-lap races, `clean` of them without a collision and the rest with one,
    /// the first `passing` of them (clean ones first) with an overtake.
    fn series(n: usize, clean: usize, passing: usize) -> SeriesScore {
        let races: Vec<_> = (0..n)
            .map(|i| (usize::from(i >= clean), 20, usize::from(i < passing)))
            .collect();
        SeriesScore::from_races(&races)
    }

    #[test]
    fn a_series_counts_its_races() {
        let s = SeriesScore::from_races(&[(0, 20, 1), (2, 20, 0), (0, 18, 3)]);
        assert_eq!(
            (s.races, s.collisions, s.laps_driven, s.overtakes),
            (3, 2, 58, 4)
        );
        assert_eq!((s.races_with_an_overtake, s.races_meeting_target), (2, 2));
        assert!((s.collisions_per_lap() - 2.0 / 58.0).abs() < 1e-12);
        assert!(s.meets_target());
        assert!(s.collisions_per_lap_upper >= s.collisions_per_lap());
        let none = SeriesScore::from_races(&[(1, 0, 0)]);
        assert!(none.collisions_per_lap().is_infinite() && !none.meets_target());
        assert!(none.to_json()["collisions_per_lap"].is_null());
    }

    #[test]
    fn ranks_by_the_chance_of_meeting_the_target_then_by_the_races_meeting_it() {
        // 100 races, 2,000 laps: 3 collisions (0.0015/lap) and 40 clean races with a pass.
        let safe_passing = series(100, 97, 40);
        // Safer, but with passes in three races from car 0's pole and two from car 1's: a
        // Jeffreys posterior puts the chance of a pass in 100 more races at 0.980 and 0.937.
        let safe_few_passes = series(100, 99, 5);
        // 0.0405/lap, all in nine races of nine collisions each, five from car 0's pole and
        // four from car 1's: the draws from either order's 50 races that take more than five of
        // those miss the target (38 % and 22 % of them).
        let near_the_bound = SeriesScore::from_races(
            &(0..100)
                .map(|i| (if i < 9 { 9 } else { 0 }, 20, 1))
                .collect::<Vec<_>>(),
        );
        // One pass in 100 races, from car 0's pole: 0.809 from that order, 0.422 from the
        // other, where 50 races had none.
        let one_pass = series(100, 100, 1);
        let no_pass = series(100, 100, 0);
        // Two collisions in every race: twice the target.
        let crashing = SeriesScore::from_races(&[(2, 20, 1); 100]);
        let chance = |s: &SeriesScore| s.chance_of_meeting_target;
        assert!(
            chance(&safe_passing) > 0.999_999,
            "{}",
            chance(&safe_passing)
        );
        assert!((chance(&safe_few_passes) - 0.9799 * 0.9375).abs() < 1e-3);
        let near = chance(&near_the_bound);
        assert!(
            near_the_bound.meets_target() && (0.35..0.6).contains(&near),
            "{near}"
        );
        assert!(one_pass.meets_target());
        assert!((chance(&one_pass) - 0.8085 * 0.4217).abs() < 1e-3);
        assert!((chance(&no_pass) - 0.4217 * 0.4217).abs() < 1e-3);
        assert_eq!(chance(&crashing), 0.0);
        // Twice the target in every race but the first, which meets it on its own: the same
        // chance as `crashing`, 0, and ahead of it on the races meeting the target.
        let crashing_after_one_clean_pass = SeriesScore::from_races(
            &(0..100)
                .map(|i| if i == 0 { (0, 20, 1) } else { (2, 20, 1) })
                .collect::<Vec<_>>(),
        );
        assert_eq!(chance(&crashing_after_one_clean_pass), 0.0);
        assert_eq!(
            crashing_after_one_clean_pass.rank(&crashing),
            Ordering::Less
        );
        let mut ranked = [
            crashing,
            no_pass,
            one_pass,
            near_the_bound,
            safe_few_passes,
            safe_passing,
        ];
        ranked.sort_by(SeriesScore::rank);
        assert_eq!(
            ranked,
            [
                safe_passing,
                safe_few_passes,
                near_the_bound,
                one_pass,
                no_pass,
                crashing
            ]
        );
        assert_eq!(SeriesScore::from_races(&[]).chance_of_meeting_target, 0.0);
    }

    #[test]
    fn the_chance_of_a_pass_grows_with_the_passes_seen_and_the_races_to_come() {
        // One race ahead, the chance is the posterior mean (passing + ½) / (raced + 1): the
        // prior's ½ with no race seen.
        assert!((chance_of_a_pass(0, 0, 1) - 0.5).abs() < 1e-12);
        assert!((chance_of_a_pass(3, 10, 1) - 3.5 / 11.0).abs() < 1e-12);
        assert_eq!(chance_of_a_pass(2, 10, 0), 0.0);
        assert!((chance_of_a_pass(0, 10, 100) - 0.695).abs() < 1e-3);
        assert!((chance_of_a_pass(1, 10, 100) - 0.9735).abs() < 1e-3);
        for raced in [0, 10, 50] {
            for future in [1, 10, 100] {
                let by_passes: Vec<f64> = (0..=raced)
                    .map(|passing| chance_of_a_pass(passing, raced, future))
                    .collect();
                // Strictly, until it rounds to 1 (28 passes in 50 races, 100 ahead).
                assert!(
                    by_passes.windows(2).all(|w| w[0] < w[1] || w[0] == 1.0),
                    "{by_passes:?}"
                );
                let longer = chance_of_a_pass(0, raced, future + 1);
                assert!(by_passes[0] < longer && longer < 1.0);
            }
        }
    }

    #[test]
    fn screens_every_pair_and_chooses_the_first_finalist_on_any_number_of_threads() {
        let race = RacingConfig::default();
        let track = load_track(&race.track).unwrap();
        let d = RacingEnv::with_track(race.clone(), track.clone())
            .unwrap()
            .spec()
            .obs_dim();
        // Into the wall at once, straight on flat out, straight on slowly; and two for car 1.
        let car0 = [(0, 2), (2, 1), (0, 1)].map(|(u, s)| constant_policy(d, u, s));
        let car1 = [(0, 1), (1, 0)].map(|(u, s)| constant_policy(d, u, s));
        let choose = |threads| choose_pair(&track, &race, [&car0, &car1], 1, threads).unwrap();
        let choice = choose(2);
        assert_eq!(choice.screening.len(), 6, "every pair screened");
        assert!(choice.screening.iter().all(|r| r.score.races == 1));
        let finalists: Vec<_> = choice.screening[..FINALISTS]
            .iter()
            .map(|r| r.candidates)
            .collect();
        let mut finals: Vec<_> = choice.finals.iter().map(|r| r.candidates).collect();
        finals.sort();
        let mut expected = finalists.clone();
        expected.sort();
        assert_eq!(finals, expected, "the screening's best race the finals");
        assert!(
            choice
                .finals
                .iter()
                .all(|r| r.score.races == FINAL_SERIES_FACTOR)
        );
        for ranked in [&choice.screening, &choice.finals] {
            assert!(
                ranked
                    .windows(2)
                    .all(|w| w[0].score.rank(&w[1].score) != Ordering::Greater),
                "{ranked:?}"
            );
        }
        assert_eq!(choice.chosen, choice.finals[0].candidates);
        assert_eq!(choose(1), choice, "the same choice on one thread");
        assert_eq!(
            choose(4),
            choice,
            "and on four, which split the pairs unevenly"
        );

        // Two pairs go straight to the final series.
        let two = choose_pair(&track, &race, [&car0[..2], &car1[..1]], 1, 2).unwrap();
        assert!(two.screening.is_empty());
        let mut raced: Vec<_> = two.finals.iter().map(|r| r.candidates).collect();
        raced.sort();
        assert_eq!(raced, [[0, 0], [1, 0]]);
        assert_eq!(two.chosen, two.finals[0].candidates);

        let alone = choose_pair(&track, &race, [&car0[..1], &car1[..1]], 20, 2).unwrap();
        assert!(alone.screening.is_empty() && alone.finals.is_empty());
        assert_eq!(alone.chosen, [0, 0], "one pair: nothing to race");
        assert!(choose_pair(&track, &race, [&car0, &[]], 1, 2).is_err());
        assert!(choose_pair(&track, &race, [&car0, &car1], 0, 2).is_err());
        assert!(choose_pair(&track, &race, [&car0, &car1], MAX_PAIR_RACES + 1, 2).is_err());
    }
}
