//! The A-EQA-style question generator: questions about a generated house with answers computed
//! from its [`SceneSpec`], written in the A-EQA schema.
//!
//! The question kinds cycle through the seven A-EQA categories, plus counting (filed under
//! `spatial understanding`, where "how many X are in the room" belongs):
//!
//! | kind | category | example | answer from |
//! |---|---|---|---|
//! | recognition | object recognition | What is the red fabric object on the sofa in the living room? | category |
//! | attribute | attribute recognition | What colour is the sofa in the living room? | colour / material |
//! | state | object state recognition | Is the lamp in the bedroom switched on? | state |
//! | support | spatial understanding | What is the vase in the dining room standing on? | receptacle |
//! | counting | spatial understanding | How many chairs are in the dining room? | count |
//! | localisation | object localization | Where is the piano? | room (+ receptacle, neighbour) |
//! | functional | functional reasoning | Where can I wash my clothes? | category with that use |
//! | knowledge | world knowledge | What in the kitchen keeps food cold? | category with that fact |
//!
//! Every question refers to its object unambiguously (checked with
//! [`super::describe::matching_instances`] or by counting instances), so the answer is a fact of
//! the scene. The start is a navigable cell of the house's largest component with a random
//! heading; `episode_history` is the scene's HM3D-style folder (`00900-gen-<seed>`, whose scene name is `gen-<seed>`), `rotation` is `[w, x, y, z]`.

use super::aeqa::AeqaQuestionRecord;
use super::describe::{Clause, matching_instances, neighbours};
use super::goat::IdValue;
use super::goat_gen::object_id;
use crate::nav::NavGrid;
use crate::scene::{ObjectSpec, RoomType, SceneSpec};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use scope_core::config::EpisodesConfig;
use scope_core::frame::{QuatWxyz, yaw_rotation};

/// The question kinds, in the order they are cycled.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum QuestionKind {
    /// What is the <attributes> object <relation>? (object recognition)
    Recognition,
    /// What colour / material is the X? (attribute recognition)
    Attribute,
    /// Is the X on / open? (object state recognition)
    State,
    /// What is the X standing on? (spatial understanding)
    Support,
    /// How many X are in the room? (spatial understanding)
    Counting,
    /// Where is the X? (object localization)
    Localisation,
    /// Where can I <do something>? (functional reasoning)
    Functional,
    /// What in the room <has a property>? (world knowledge)
    Knowledge,
}

impl QuestionKind {
    /// All kinds in cycle order.
    pub const ALL: [QuestionKind; 8] = [
        QuestionKind::Recognition,
        QuestionKind::Attribute,
        QuestionKind::State,
        QuestionKind::Support,
        QuestionKind::Counting,
        QuestionKind::Localisation,
        QuestionKind::Functional,
        QuestionKind::Knowledge,
    ];

    /// The A-EQA category string the kind is written under.
    pub fn category(self) -> &'static str {
        match self {
            QuestionKind::Recognition => "object recognition",
            QuestionKind::Attribute => "attribute recognition",
            QuestionKind::State => "object state recognition",
            QuestionKind::Support | QuestionKind::Counting => "spatial understanding",
            QuestionKind::Localisation => "object localization",
            QuestionKind::Functional => "functional reasoning",
            QuestionKind::Knowledge => "world knowledge",
        }
    }

    fn tag(self) -> &'static str {
        match self {
            QuestionKind::Recognition => "recognition",
            QuestionKind::Attribute => "attribute",
            QuestionKind::State => "state",
            QuestionKind::Support => "support",
            QuestionKind::Counting => "counting",
            QuestionKind::Localisation => "localisation",
            QuestionKind::Functional => "functional",
            QuestionKind::Knowledge => "knowledge",
        }
    }
}

/// What things are for: category → "Where can I …?" activity.
const USES: &[(&str, &str)] = &[
    ("washing_machine", "wash my clothes"),
    ("clothes_dryer", "dry my laundry"),
    ("bathtub", "take a bath"),
    ("shower", "take a shower"),
    ("oven", "bake a cake"),
    ("bed", "take a nap"),
    ("piano", "play some music"),
    ("exercise_bike", "do a workout"),
    ("dishwasher", "clean a pile of dirty plates"),
    ("coffee_machine", "make an espresso"),
    ("desk", "sit down to work on my laptop"),
    ("dining_table", "have dinner with my family"),
    ("toilet", "use the toilet"),
    ("sink", "wash my hands"),
    ("sofa", "lie down and watch a film"),
    ("trash_can", "throw away some rubbish"),
    ("bookshelf", "find a book to read"),
    ("mirror", "check how I look"),
];

/// Facts of the world: category → "What in the <room> …?" property.
const FACTS: &[(&str, &str)] = &[
    ("refrigerator", "keeps food cold"),
    ("microwave", "can reheat a bowl of soup in two minutes"),
    ("clock", "tells the time"),
    ("plant", "needs to be watered regularly"),
    ("tv", "can show the evening news"),
    ("radiator", "warms the room in winter"),
    ("fireplace", "can burn firewood"),
    ("lamp", "gives light when it is dark"),
    ("printer", "puts documents on paper"),
    ("oven", "gets hot enough to roast a chicken"),
    ("washing_machine", "spins clothes in soapy water"),
    ("book", "can be read"),
    ("vase", "can hold cut flowers"),
    ("towel", "dries you after a shower"),
];

fn words(category: &str) -> String {
    super::describe::category_words(category)
}

fn capitalised(s: &str) -> String {
    let mut c = s.chars();
    match c.next() {
        Some(f) => f.to_uppercase().chain(c).collect(),
        None => String::new(),
    }
}

/// The plural of a category's words (`bookshelf` → `bookshelves`, `bench` → `benches`).
pub fn plural(category: &str) -> String {
    let w = words(category);
    if let Some(stem) = w.strip_suffix("shelf") {
        format!("{stem}shelves")
    } else if ["s", "sh", "ch", "x"].iter().any(|e| w.ends_with(e)) {
        format!("{w}es")
    } else {
        format!("{w}s")
    }
}

fn number_word(n: usize) -> String {
    const W: [&str; 11] = [
        "zero", "one", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten",
    ];
    W.get(n).map_or_else(|| n.to_string(), |w| (*w).to_owned())
}

/// One generated question before it gets a start pose.
#[derive(Clone, Debug, PartialEq)]
pub struct Question {
    /// The kind.
    pub kind: QuestionKind,
    /// The question text.
    pub question: String,
    /// The reference answer.
    pub answer: String,
    /// Further accepted answers.
    pub extra_answers: Vec<String>,
    /// The object it is about.
    pub object: Option<scope_core::ids::InstanceId>,
}

struct Ask<'a> {
    scene: &'a SceneSpec,
    cfg: &'a EpisodesConfig,
}

impl Ask<'_> {
    fn room_type(&self, o: &ObjectSpec) -> Option<RoomType> {
        self.scene.room(o.room).map(|r| r.room_type)
    }

    /// Whether `o` is the only instance of its category in rooms of its room type.
    fn unique_in_room_type(&self, o: &ObjectSpec) -> Option<RoomType> {
        let t = self.room_type(o)?;
        (matching_instances(self.scene, &o.category, &[Clause::Room(t)], self.cfg) == [o.instance])
            .then_some(t)
    }

    fn q(&self, kind: QuestionKind, o: Option<&ObjectSpec>, q: String, a: String) -> Question {
        Question {
            kind,
            question: q,
            answer: a,
            extra_answers: Vec::new(),
            object: o.map(|o| o.instance),
        }
    }

    fn ask(&self, kind: QuestionKind, o: &ObjectSpec, rng: &mut ChaCha8Rng) -> Option<Question> {
        let cat = words(&o.category);
        match kind {
            QuestionKind::Recognition => {
                let t = self.room_type(o)?;
                let (relation, clause) = match o.support.and_then(|s| self.scene.object(s)) {
                    Some(s) => (
                        format!("on the {}", words(&s.category)),
                        Clause::On(s.category.clone()),
                    ),
                    None => {
                        let n = neighbours(self.scene, o, self.cfg).first().copied()?;
                        (
                            format!("next to the {}", words(&n.category)),
                            Clause::Near(n.category.clone()),
                        )
                    }
                };
                let clauses = [
                    Clause::Color(o.color.name.clone()),
                    Clause::Material(o.material),
                    clause,
                    Clause::Room(t),
                ];
                // Unambiguous among every object of the house, whatever its category.
                let mut cats: Vec<&str> = self
                    .scene
                    .objects
                    .iter()
                    .map(|x| x.category.as_str())
                    .collect();
                cats.sort_unstable();
                cats.dedup();
                let n: usize = cats
                    .iter()
                    .map(|c| matching_instances(self.scene, c, &clauses, self.cfg).len())
                    .sum();
                (n == 1).then(|| {
                    self.q(
                        kind,
                        Some(o),
                        format!(
                            "What is the {} {} object {relation} in the {}?",
                            o.color.name,
                            o.material.adjective(),
                            t.words()
                        ),
                        capitalised(&cat),
                    )
                })
            }
            QuestionKind::Attribute => {
                let t = self.unique_in_room_type(o)?;
                let mut q = if rng.random_bool(0.5) {
                    self.q(
                        kind,
                        Some(o),
                        format!("What colour is the {cat} in the {}?", t.words()),
                        capitalised(&o.color.name),
                    )
                } else {
                    self.q(
                        kind,
                        Some(o),
                        format!("What is the {cat} in the {} made of?", t.words()),
                        capitalised(o.material.noun()),
                    )
                };
                q.extra_answers = vec![format!("{} {}", o.color.name, o.material.noun())];
                Some(q)
            }
            QuestionKind::State => {
                let state = o.state.as_deref()?;
                let t = self.unique_in_room_type(o)?;
                let (asked, yes) = match state {
                    "on" | "off" => ("switched on", state == "on"),
                    _ => ("open", state == "open"),
                };
                let mut q = self.q(
                    kind,
                    Some(o),
                    format!("Is the {cat} in the {} {asked}?", t.words()),
                    if yes { "Yes" } else { "No" }.into(),
                );
                q.extra_answers = vec![format!("It is {state}")];
                Some(q)
            }
            QuestionKind::Support => {
                let s = o.support.and_then(|s| self.scene.object(s))?;
                let t = self.unique_in_room_type(o)?;
                let mut q = self.q(
                    kind,
                    Some(o),
                    format!("What is the {cat} in the {} standing on?", t.words()),
                    format!("On the {}", words(&s.category)),
                );
                q.extra_answers = vec![format!("The {}", words(&s.category))];
                Some(q)
            }
            QuestionKind::Counting => {
                // Only rooms whose type is unique in the house, so "the <room>" is one room.
                let t = self.room_type(o)?;
                let same_type = self.scene.rooms.iter().filter(|r| r.room_type == t).count();
                if same_type != 1 || matches!(o.category.as_str(), "toilet_paper" | "stairs") {
                    return None;
                }
                let n = self
                    .scene
                    .objects
                    .iter()
                    .filter(|x| x.room == o.room && x.category == o.category)
                    .count();
                let mut q = self.q(
                    kind,
                    Some(o),
                    format!(
                        "How many {} are there in the {}?",
                        plural(&o.category),
                        t.words()
                    ),
                    capitalised(&number_word(n)),
                );
                q.extra_answers = vec![n.to_string()];
                Some(q)
            }
            QuestionKind::Localisation => {
                let t = self.room_type(o)?;
                let (subject, clauses) =
                    if matching_instances(self.scene, &o.category, &[], self.cfg) == [o.instance] {
                        (cat.clone(), vec![])
                    } else {
                        let c = vec![Clause::Color(o.color.name.clone())];
                        (format!("{} {cat}", o.color.name), c)
                    };
                if matching_instances(self.scene, &o.category, &clauses, self.cfg) != [o.instance] {
                    return None;
                }
                let mut q = self.q(
                    kind,
                    Some(o),
                    format!("Where is the {subject}?"),
                    format!("In the {}", t.words()),
                );
                if let Some(s) = o.support.and_then(|s| self.scene.object(s)) {
                    q.extra_answers
                        .push(format!("On the {}", words(&s.category)));
                }
                if let Some(n) = neighbours(self.scene, o, self.cfg).first() {
                    q.extra_answers
                        .push(format!("Next to the {}", words(&n.category)));
                }
                Some(q)
            }
            QuestionKind::Functional => {
                let (_, activity) = USES.iter().find(|(c, _)| *c == o.category)?;
                let t = self.room_type(o)?;
                let mut q = self.q(
                    kind,
                    Some(o),
                    format!("Where can I {activity}?"),
                    format!("At the {cat} in the {}", t.words()),
                );
                let mut others: Vec<String> = self
                    .scene
                    .objects
                    .iter()
                    .filter(|x| x.category == o.category && x.instance != o.instance)
                    .filter_map(|x| self.room_type(x))
                    .filter(|r| *r != t)
                    .map(|r| format!("At the {cat} in the {}", r.words()))
                    .collect();
                others.sort();
                others.dedup();
                q.extra_answers = others;
                Some(q)
            }
            QuestionKind::Knowledge => {
                let (_, fact) = FACTS.iter().find(|(c, _)| *c == o.category)?;
                let t = self.room_type(o)?;
                // No other category in rooms of that type may share the fact.
                let mut q = self.q(
                    kind,
                    Some(o),
                    format!("What in the {} {fact}?", t.words()),
                    capitalised(&format!("the {cat}")),
                );
                q.extra_answers = vec![cat.clone()];
                let clash = FACTS.iter().any(|(c, f)| {
                    *c != o.category
                        && f == fact
                        && !matching_instances(self.scene, c, &[Clause::Room(t)], self.cfg)
                            .is_empty()
                });
                (!clash).then_some(q)
            }
        }
    }
}

/// The questions about `scene`: up to `cfg.aeqa_questions_per_house`, cycling through
/// [`QuestionKind::ALL`] (a kind the house cannot support is skipped). Deterministic per seed.
pub fn generate_questions(scene: &SceneSpec, cfg: &EpisodesConfig) -> Vec<Question> {
    let mut rng = ChaCha8Rng::seed_from_u64(scene.seed ^ 0x4145_5141_0000_0002);
    let ask = Ask { scene, cfg };
    let mut order: Vec<&ObjectSpec> = scene.objects.iter().collect();
    let mut out = Vec::new();
    let mut asked: Vec<(QuestionKind, scope_core::ids::InstanceId)> = Vec::new();
    let mut misses = 0;
    let want = cfg.aeqa_questions_per_house as usize;
    let mut k = 0usize;
    while out.len() < want && misses < QuestionKind::ALL.len() {
        let kind = QuestionKind::ALL[k % QuestionKind::ALL.len()];
        k += 1;
        order.shuffle(&mut rng);
        let found = order.iter().find_map(|o| {
            if asked.contains(&(kind, o.instance)) {
                return None;
            }
            ask.ask(kind, o, &mut rng)
        });
        match found {
            Some(q) => {
                misses = 0;
                if let Some(id) = q.object {
                    asked.push((kind, id));
                }
                out.push(q);
            }
            None => misses += 1,
        }
    }
    out
}

/// The questions about `scene` as A-EQA records, each starting at a random navigable cell of the
/// largest component of `nav` with a random heading. Empty when nothing is navigable.
pub fn generate_aeqa(
    scene: &SceneSpec,
    nav: &NavGrid,
    cfg: &EpisodesConfig,
) -> Vec<AeqaQuestionRecord> {
    let Some(main) = (1..=nav.component_count() as u32)
        .max_by_key(|&l| (nav.component_cells(l), std::cmp::Reverse(l)))
    else {
        return Vec::new();
    };
    let cells: Vec<usize> = nav
        .components()
        .iter()
        .enumerate()
        .filter(|(_, l)| **l == main)
        .map(|(k, _)| k)
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(scene.seed ^ 0x4145_5141_0000_0003);
    let name = &scene.scene_id.0;
    generate_questions(scene, cfg)
        .into_iter()
        .enumerate()
        .map(|(i, q)| {
            let cell = cells[rng.random_range(0..cells.len())];
            let p = nav.cell_center(cell % nav.width(), cell / nav.width());
            let yaw = rng.random_range(-std::f32::consts::PI..std::f32::consts::PI);
            let obj = q.object.and_then(|id| scene.object(id));
            AeqaQuestionRecord {
                question: q.question,
                answer: q.answer,
                category: q.kind.category().into(),
                question_id: format!("{name}-{i:02}-{}", q.kind.tag()),
                episode_history: super::hm3d::Hm3dScene::generated(name).folder(),
                extra_answers: (!q.extra_answers.is_empty()).then_some(q.extra_answers),
                position: [p.x, p.y, p.z],
                rotation: QuatWxyz::from_unit(&yaw_rotation(yaw)),
                object_id: obj.map(|o| IdValue::Str(object_id(o))),
                class: obj.map(|o| o.category.clone()),
            }
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plurals() {
        assert_eq!(plural("bookshelf"), "bookshelves");
        assert_eq!(plural("chair"), "chairs");
        assert_eq!(plural("coffee_table"), "coffee tables");
        assert_eq!(plural("bench"), "benches");
        assert_eq!(plural("glass"), "glasses");
        assert_eq!(plural("tv"), "TVs");
    }

    #[test]
    fn kinds_cover_the_seven_categories() {
        let cats: std::collections::BTreeSet<&str> =
            QuestionKind::ALL.iter().map(|k| k.category()).collect();
        let real: std::collections::BTreeSet<&str> =
            super::super::aeqa::AEQA_CATEGORIES.into_iter().collect();
        assert_eq!(cats, real);
    }
}
