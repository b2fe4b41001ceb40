//! Commonsense helpers over the priors: category matching, room likelihoods, goal relevance,
//! co-occurrence, and the category/room a question mentions.

use super::{Answerer, STRUCTURE, Seen};

/// A crop shows its object (a model can tell what is centred in it) when the object covers at
/// least this share of it; below, the crop shows something else.
pub(super) const CROP_SHOWS_SHARE: f32 = 0.02;
use crate::request::{GoalGrounding, GoalKind};
use scope_core::priors::Priors;

pub(super) fn norm_cat(s: &str) -> String {
    s.trim().to_ascii_lowercase().replace([' ', '-'], "_")
}

/// Whether two category names mean the same category (directly or through the priors' tags).
pub(super) fn same_category(priors: &Priors, a: &str, b: &str) -> bool {
    let (na, nb) = (norm_cat(a), norm_cat(b));
    if na == nb {
        return true;
    }
    match (
        priors.resolve(&a.replace('_', " ")),
        priors.resolve(&b.replace('_', " ")),
    ) {
        (Some(x), Some(y)) => x.category == y.category,
        _ => false,
    }
}

impl Answerer<'_> {
    pub(super) fn room_weights(&self, seen: &Seen) -> Vec<(String, f64)> {
        let keys: Vec<String> = self.priors.room_region_counts.keys().cloned().collect();
        let total: f64 = self
            .priors
            .room_region_counts
            .values()
            .map(|v| *v as f64)
            .sum::<f64>()
            .max(1.0);
        let mut w: Vec<(String, f64)> = keys
            .iter()
            .map(|k| {
                let prior =
                    self.priors.room_region_counts.get(k).copied().unwrap_or(0) as f64 / total;
                let mut l = prior.max(1e-3);
                for (c, _) in &seen.categories {
                    if let Some(cp) = self.priors.resolve(&c.replace('_', " ")) {
                        l *= cp.p_in(k) as f64 + 0.02;
                    }
                }
                if let Some(room) = &seen.room {
                    l *= if norm_cat(room) == *k { 10.0 } else { 0.5 };
                }
                (k.clone(), l)
            })
            .collect();
        let sum: f64 = w.iter().map(|(_, v)| v).sum::<f64>().max(1e-12);
        for (_, v) in &mut w {
            *v /= sum;
        }
        w
    }

    /// How likely the goal is to be found going towards what was seen, in [0, 1].
    pub(super) fn relevance(&self, goal: &GoalGrounding, seen: &Seen) -> f32 {
        if seen
            .categories
            .iter()
            .any(|(c, _)| same_category(self.priors, c, &goal.category))
        {
            return 1.0;
        }
        let Some(gp) = self.priors.resolve(&goal.category.replace('_', " ")) else {
            return 0.3;
        };
        let max = gp
            .p_present
            .values()
            .copied()
            .fold(0.0f32, f32::max)
            .max(1e-3);
        let p: f64 = self
            .room_weights(seen)
            .iter()
            .map(|(k, w)| w * gp.p_in(k) as f64)
            .sum();
        // Little seen, little evidence: damp towards "Low".
        let evidence = 0.4 + 0.6 * (seen.categories.len() as f32 / 2.0).min(1.0);
        ((p as f32) / max * evidence).clamp(0.0, 0.95)
    }

    pub(super) fn cooccurrence(&self, class: &str, goal: &str) -> f64 {
        if same_category(self.priors, class, goal) {
            return 10.0;
        }
        let (Some(c), Some(g)) = (
            self.priors.resolve(&class.replace('_', " ")),
            self.priors.resolve(&goal.replace('_', " ")),
        ) else {
            return 0.0;
        };
        let total: f64 = self
            .priors
            .room_region_counts
            .values()
            .map(|v| *v as f64)
            .sum::<f64>()
            .max(1.0);
        self.priors
            .room_region_counts
            .iter()
            .map(|(k, n)| (*n as f64 / total) * c.p_in(k) as f64 * g.p_in(k) as f64)
            .sum()
    }

    /// What an object of a decision prompt is, as the model sees it. With a crop: the object
    /// itself (its true category, whatever the detector called it) when the crop shows it — at
    /// least [`CROP_SHOWS_SHARE`] of it — and otherwise the largest object the crop does show
    /// (a crop of the wrong thing, e.g. of a false detection, misleads). Without a crop, or with one showing no object: the
    /// detector's class name and the instance behind it.
    pub(super) fn seen_object(
        &self,
        o: &crate::request::ObjectGrounding,
    ) -> (String, Option<scope_core::InstanceId>) {
        let Some(im) = o.crop.and_then(|c| self.g.image(c)) else {
            return (o.category.clone(), o.instance);
        };
        let objects: Vec<_> = im
            .visible
            .iter()
            .filter(|v| !STRUCTURE.contains(&v.category.as_str()))
            .collect();
        let own = o
            .instance
            .and_then(|i| objects.iter().position(|v| v.id == i));
        match (own, objects.first()) {
            (Some(k), _) if objects[k].pixel_share >= CROP_SHOWS_SHARE => {
                (objects[k].category.clone(), Some(objects[k].id))
            }
            (_, Some(v)) => (v.category.clone(), Some(v.id)),
            (_, None) => (o.category.clone(), o.instance),
        }
    }

    pub(super) fn object_matches(
        &self,
        goal: &GoalGrounding,
        category: &str,
        instance: Option<scope_core::InstanceId>,
    ) -> bool {
        match (goal.kind, goal.instance) {
            (GoalKind::Object, _) | (_, None) => {
                same_category(self.priors, category, &goal.category)
            }
            (_, Some(want)) => instance == Some(want),
        }
    }

    /// The first category the question names (two-word names first, plurals accepted).
    pub(super) fn mentioned_category(
        &self,
        w: &[String],
    ) -> Option<&scope_core::priors::CategoryPrior> {
        let resolve = |name: &str| {
            self.priors
                .resolve(name)
                .or_else(|| name.strip_suffix('s').and_then(|n| self.priors.resolve(n)))
        };
        (0..w.len()).find_map(|i| {
            w.get(i + 1)
                .and_then(|next| resolve(&format!("{} {next}", w[i])))
                .or_else(|| resolve(&w[i]))
        })
    }

    /// The room type the question names, if any (`living room` → `living_room`).
    pub(super) fn mentioned_room(&self, w: &[String]) -> Option<&str> {
        let rooms = &self.priors.room_region_counts;
        (0..w.len()).find_map(|i| {
            let two = w.get(i + 1).map(|next| format!("{}_{next}", w[i]));
            two.and_then(|k| rooms.get_key_value(&k))
                .or_else(|| rooms.get_key_value(&w[i]))
                .map(|(k, _)| k.as_str())
        })
    }

    /// The room type where a category is most often present.
    pub(super) fn likeliest_room<'p>(
        &self,
        c: &'p scope_core::priors::CategoryPrior,
    ) -> Option<&'p str> {
        c.p_present
            .iter()
            .filter(|(_, p)| **p > 0.0)
            .max_by(|a, b| a.1.total_cmp(b.1))
            .map(|(k, _)| k.as_str())
    }

    /// The category most often present in a room type.
    pub(super) fn commonest_in(&self, room: &str) -> Option<&str> {
        self.priors
            .categories
            .iter()
            .filter(|c| c.p_in(room) > 0.0 && !STRUCTURE.contains(&c.category.as_str()))
            .max_by(|a, b| a.p_in(room).total_cmp(&b.p_in(room)))
            .map(|c| c.category.as_str())
    }
}
