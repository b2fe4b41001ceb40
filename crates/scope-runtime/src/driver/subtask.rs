//! The subtask loop: the task of a subtask, its steps (observe, decide, move) until it ends,
//! the moves and geodesic distances, and the subtask's record.

use super::Driver;
use super::ProgressEvent;
use super::record::decision_row;
use crate::messages::{Geodesic, Hop, Move, Moved, PlanHop, PlanTarget, RenderGoal};
use crate::record::{SubtaskEnd, SubtaskRecord, VlmUsage};
use crate::spec::{GoalKindTag, SubtaskGoal, SubtaskSpec};
use crate::supervise::{ActorError, gone, guarded};
use scope_agent::step::{EndReason, EqaTask, StepOutcome, Task};
use scope_core::frame::yaw_towards;
use scope_core::{InstanceId, Point3};
use scope_map::FrontierId;
use scope_vlm::prompt::Goal;
use scope_vlm::request::GoalKind;
use std::sync::Arc;
use tracing::Instrument as _;

/// The agent's task of a subtask being made ([`Driver::task_of`]): an image goal's picture is
/// asked of the env when the subtask starts and awaited when the task is first needed.
pub(super) type PendingTask =
    std::pin::Pin<Box<dyn Future<Output = Result<Task, ActorError>> + Send>>;

/// The agent's task for `goal` of kind `kind`, with an image goal's rendered `picture`.
fn task_with(goal: SubtaskGoal, kind: GoalKindTag, picture: Option<Arc<scope_vlm::Image>>) -> Task {
    match goal {
        SubtaskGoal::Goat {
            category,
            description,
            instance,
            ..
        } => {
            let mut goal = Goal::object(category);
            goal.kind = match kind {
                GoalKindTag::Description => GoalKind::Description,
                GoalKindTag::Image => GoalKind::Image,
                _ => GoalKind::Object,
            };
            goal.description = description;
            goal.image = picture;
            goal.instance = instance;
            Task::Goat(goal)
        }
        SubtaskGoal::Question {
            question,
            answer,
            answer_instances,
            ..
        } => Task::Eqa(EqaTask {
            question,
            grounding_answer: Some(answer),
            grounding_instances: answer_instances,
        }),
    }
}

impl Driver<'_> {
    /// The agent's task of `sub`, asked now and made when awaited: an image goal's picture is
    /// sent to the env at once (its `actor.env` span under `parent`), so that it renders beside
    /// the subtask's first observation rather than before it ([`Driver::run_subtask`] awaits
    /// the task once that observation is in, before the first decision).
    pub(super) fn task_of(&self, sub: &SubtaskSpec, parent: &tracing::Span) -> PendingTask {
        let picture = match &sub.goal {
            SubtaskGoal::Goat { image: Some(g), .. } => Some(self.actors.env.send(RenderGoal {
                parent: parent.clone(),
                subtask: sub.index as u32,
                goal: g.clone(),
            })),
            _ => None,
        };
        let (goal, kind) = (sub.goal.clone(), sub.kind);
        Box::pin(async move {
            let picture = match picture {
                Some(asked) => Some(asked.await.map_err(gone("env"))??),
                None => None,
            };
            Ok(task_with(goal, kind, picture))
        })
    }

    /// Awaits the subtask's task if it is still `pending` and hands it to the agent's actors
    /// (once: `pending` is then empty).
    async fn hand_over(&self, pending: &mut Option<PendingTask>) -> Result<(), ActorError> {
        if let Some(task) = pending.take() {
            let task = task.await?;
            self.actors.agent.new_subtask(&task);
        }
        Ok(())
    }

    async fn plan(&self, target: PlanTarget) -> Result<Option<Hop>, ActorError> {
        self.actors
            .perception
            .send(PlanHop {
                parent: tracing::Span::current(),
                step: self.step,
                from: self.pos,
                target,
                max_hop_m: self.cfg().agent.max_hop_m,
            })
            .await
            .map_err(gone("perception"))?
    }

    /// Moves along `hop`; returns the distance travelled (metres).
    async fn go(&mut self, hop: &Hop, traj: &mut Vec<[f32; 3]>) -> Result<f32, ActorError> {
        let out = self
            .actors
            .env
            .send(Move {
                parent: tracing::Span::current(),
                step: self.step,
                from: self.pos,
                to: hop.to,
                max_hop_m: self.cfg().agent.max_hop_m,
            })
            .await
            .map_err(gone("env"))??;
        if (hop.to - self.pos).norm() > 1e-3 {
            self.yaw = yaw_towards(&self.pos, &hop.to);
        }
        self.pos = out.position;
        traj.push([self.pos.x, self.pos.y, self.pos.z]);
        let bytes = self
            .actors
            .perception
            .send(Moved {
                parent: tracing::Span::current(),
                position: self.pos,
            })
            .await
            .map_err(gone("perception"))??;
        self.map_bytes = self.map_bytes.max(bytes);
        Ok(out.travelled_m)
    }

    async fn geodesic(&self, targets: &[Point3]) -> Result<Option<f32>, ActorError> {
        self.geodesic_later(self.pos, targets, false).await
    }

    /// The geodesic distance from `from` to the nearest of `targets`, asked now and answered
    /// when awaited; with `later`, worked out at low priority (see [`Geodesic::later`]).
    fn geodesic_later(
        &self,
        from: Point3,
        targets: &[Point3],
        later: bool,
    ) -> impl Future<Output = Result<Option<f32>, ActorError>> + use<> {
        let asked = self.actors.env.send(Geodesic {
            parent: tracing::Span::current(),
            from,
            targets: targets.to_vec(),
            later,
        });
        async move { asked.await.map_err(gone("env"))? }
    }

    /// Runs subtask `sub` whose agent task `task` ([`Driver::task_of`]) is still being made: it
    /// is awaited, and handed to the agent's actors, once the first step has observed (or when
    /// the subtask ends without a step).
    pub(super) async fn run_subtask(
        &mut self,
        sub: &SubtaskSpec,
        task: PendingTask,
    ) -> Result<SubtaskRecord, ActorError> {
        let cfg = self.ctx.cfg.clone();
        let mut task = Some(task);
        // The start distance only scores the subtask: it is worked out beside the steps, at
        // low priority, and read at the end. It is asked once the first step has observed:
        // at a concurrent run's start every episode's first views keep the cores busy, and the
        // VLM calls that follow leave them idle.
        let start = self.pos;
        let mut d_gt_pending = None;
        let mut usage = VlmUsage::default();
        let mut traj = vec![[self.pos.x, self.pos.y, self.pos.z]];
        let mut decisions = Vec::new();
        let mut path_m = 0.0f32;
        let mut steps = 0u32;
        let mut committed: Option<(InstanceId, Option<f32>, bool)> = None;
        let mut final_conf = None;
        let mut forced_final = false;
        let mut answer = None;
        let mut progress: Option<(FrontierId, f32, u32)> = None;
        let mut last_map: Option<Arc<crate::live::LiveMap>> = None;
        // A-EQA: the observation point of the snapshot the answer came from, while the agent
        // walks there before answering (METHOD.md §14; the walk counts in the path).
        let mut observing: Option<Point3> = None;
        let budget = sub.budget.steps(self.cfg(), self.area_m2);
        let end = loop {
            if steps >= budget {
                // An answer already given stands; the walk to its view point was cut short.
                break if answer.is_some() {
                    SubtaskEnd::Answered
                } else {
                    SubtaskEnd::Budget
                };
            }
            guarded("driver", || self.fault.check("driver", self.step))?;
            // Every await of the step runs in its span; the slot lends it to the stream loops
            // until the iteration ends (on every path: continue, break, error).
            let span = tracing::info_span!("step", step = self.step);
            let _current = self.actors.step_span.set(&span);
            // The first step of every subtask looks around (the reference restarts its step
            // counter per subtask).
            let obs = self.observe(steps == 0).instrument(span.clone()).await?;
            self.hand_over(&mut task).await?;
            if d_gt_pending.is_none() && !sub.view_points.is_empty() {
                d_gt_pending = Some(self.geodesic_later(start, &sub.view_points, true));
            }
            steps += 1;
            metrics::counter!("scope_steps_total").increment(1);
            self.ctx.progress.event(ProgressEvent::Step {
                index: self.spec.index,
            });
            let mut target_object = committed.map(|c| c.0);
            if committed.is_some() || observing.is_some() {
                let (shown, map) = self
                    .graph_view(&obs, sub, &traj)
                    .instrument(span.clone())
                    .await?;
                self.record_view(
                    sub,
                    obs.forward.clone(),
                    sight_frontiers(&obs, &shown, &[]),
                    map.clone(),
                );
                last_map = map.or(last_map);
            } else {
                let (rep, rendered) = self
                    .decide(&obs, &mut usage)
                    .instrument(span.clone())
                    .await?;
                let (shown, map) = self
                    .graph_view(&obs, sub, &traj)
                    .instrument(span.clone())
                    .await?;
                self.record_view(
                    sub,
                    obs.forward.clone(),
                    sight_frontiers(&obs, &shown, &rendered),
                    map.clone(),
                );
                last_map = map.or(last_map);
                for d in &rep.decisions {
                    decisions.push(decision_row(self.step, d, &shown));
                }
                match rep.outcome {
                    StepOutcome::Frontier { id, .. } => {
                        let Some(f) = obs.frontiers.iter().find(|f| f.id == id) else {
                            self.given_up.insert(id);
                            self.step += 1;
                            continue;
                        };
                        let plan = self.plan(PlanTarget::Point(f.nav_point));
                        match plan.instrument(span.clone()).await? {
                            None => {
                                self.given_up.insert(id);
                            }
                            Some(hop) => {
                                let dist = hop.remaining_m;
                                match &mut progress {
                                    Some((pid, best, stalls)) if *pid == id => {
                                        if dist < *best - 0.25 {
                                            *best = dist;
                                            *stalls = 0;
                                        } else {
                                            *stalls += 1;
                                            if *stalls >= cfg.runtime.stall_steps {
                                                self.given_up.insert(id);
                                            }
                                        }
                                    }
                                    _ => progress = Some((id, dist, 0)),
                                }
                                let moved =
                                    self.go(&hop, &mut traj).instrument(span.clone()).await?;
                                path_m += moved;
                                if moved < 0.05 {
                                    self.given_up.insert(id);
                                }
                                if dist <= cfg.agent.max_hop_m + 0.05 {
                                    // At the navigation point: face the frontier; it is given
                                    // up if it survives the next look.
                                    self.yaw = yaw_towards(&self.pos, &f.centroid);
                                    self.given_up.insert(id);
                                }
                            }
                        }
                    }
                    StepOutcome::Object {
                        instance,
                        confidence,
                        forced,
                        ..
                    } => {
                        committed = Some((instance, confidence, forced));
                        final_conf = confidence;
                        forced_final = forced;
                        target_object = Some(instance);
                    }
                    StepOutcome::Answer {
                        snapshot,
                        answer: a,
                        confidence,
                        forced,
                    } => {
                        answer = Some(a);
                        final_conf = confidence;
                        forced_final = forced;
                        let near = cfg.map.planning.observe_distance_aeqa_m;
                        let point = obs
                            .snapshots
                            .get(snapshot)
                            .map(|s| {
                                Point3::new(s.view_point_xz[0], self.pos.y, s.view_point_xz[1])
                            })
                            .filter(|p| (p - self.pos).norm() > near);
                        match point {
                            Some(p) => observing = Some(p),
                            None => {
                                self.step += 1;
                                break SubtaskEnd::Answered;
                            }
                        }
                    }
                    StepOutcome::End(EndReason::AttemptsExhausted) => {
                        self.step += 1;
                        break SubtaskEnd::AttemptsExhausted;
                    }
                    StepOutcome::End(EndReason::NoOptions) => {
                        self.step += 1;
                        break SubtaskEnd::NoOptions;
                    }
                    StepOutcome::End(EndReason::RejectedAtLimit) => {
                        self.step += 1;
                        break SubtaskEnd::RejectedAtLimit;
                    }
                }
            }
            if let Some(point) = observing {
                let near = cfg.map.planning.observe_distance_aeqa_m;
                match self
                    .plan(PlanTarget::Point(point))
                    .instrument(span.clone())
                    .await?
                {
                    // Nowhere nearer to go on the agent's map: it answers from where it stands.
                    None => {
                        self.step += 1;
                        break SubtaskEnd::Answered;
                    }
                    Some(hop) => {
                        let moved = self.go(&hop, &mut traj).instrument(span.clone()).await?;
                        path_m += moved;
                        if (point - self.pos).norm() <= near || moved < 0.05 {
                            self.step += 1;
                            break SubtaskEnd::Answered;
                        }
                    }
                }
            }
            if let Some(inst) = target_object {
                match self
                    .plan(PlanTarget::Object(inst))
                    .instrument(span.clone())
                    .await?
                {
                    None => {
                        self.step += 1;
                        break SubtaskEnd::Unreachable;
                    }
                    Some(hop) if hop.remaining_m <= cfg.runtime.arrive_distance_m => {
                        self.step += 1;
                        break SubtaskEnd::Reached;
                    }
                    Some(hop) => {
                        path_m += self.go(&hop, &mut traj).instrument(span.clone()).await?;
                        if (hop.goal - self.pos).norm() <= cfg.runtime.arrive_distance_m {
                            self.step += 1;
                            break SubtaskEnd::Reached;
                        }
                    }
                }
            }
            self.step += 1;
        };
        // A subtask that ended before its first observation still hands its task over.
        self.hand_over(&mut task).await?;
        let d_gt = match d_gt_pending {
            Some(pending) => pending.await?,
            None if !sub.view_points.is_empty() => {
                self.geodesic_later(start, &sub.view_points, false).await?
            }
            None => None,
        };
        // Success and SPL are GOAT's; a question's view points only give LLM-SPL its d_gt.
        let (final_d, success, spl) =
            if sub.view_points.is_empty() || sub.kind == GoalKindTag::Question {
                (None, None, None)
            } else {
                let fd = self.geodesic(&sub.view_points).await?;
                match d_gt {
                    None => (fd, None, None),
                    Some(dg) => {
                        let ok = fd.is_some_and(|d| d < cfg.runtime.success_distance_m);
                        let spl = if ok {
                            f64::from(dg) / f64::from(dg.max(path_m)).max(1e-9)
                        } else {
                            0.0
                        };
                        (fd, Some(ok), Some(if dg <= 0.0 && ok { 1.0 } else { spl }))
                    }
                }
            };
        let (goal, goal_instances, reference) = match &sub.goal {
            SubtaskGoal::Goat {
                category,
                goal_instances,
                ..
            } => (category.clone(), goal_instances.clone(), None),
            SubtaskGoal::Question {
                question, answer, ..
            } => (question.clone(), Vec::new(), Some(answer.clone())),
        };
        self.usage.merge(&usage);
        // The agent's own map at the end: the last step's grid, frontiers and potentials, with
        // the whole trajectory and the final position.
        let agent_map_png = last_map.and_then(|m| {
            let mut m = (*m).clone();
            m.trajectory = traj.iter().map(|p| Point3::new(p[0], p[1], p[2])).collect();
            m.agent = self.pos;
            m.render_png(cfg.runtime.map_px_per_cell)
                .map_err(|e| tracing::warn!(error = %e, "cannot draw the subtask's agent map"))
                .ok()
        });
        Ok(SubtaskRecord {
            episode_index: self.spec.index,
            episode_id: self.spec.id.clone(),
            scene: self.spec.scene.clone(),
            subtask: sub.index,
            goal_type: sub.kind,
            goal,
            success,
            spl,
            d_gt_m: d_gt,
            final_distance_m: final_d,
            path_m,
            steps,
            budget,
            end,
            chosen_instance: committed.map(|c| c.0.0),
            chosen_correct: committed.map(|c| goal_instances.contains(&c.0)),
            final_confidence: final_conf,
            forced: forced_final,
            answer,
            reference_answer: reference,
            trajectory: traj,
            decisions,
            vlm: usage,
            agent_map_png,
        })
    }
}

/// The step's frontiers as the episode view shows them: pictures (the snapshot the step began
/// with, or the one `rendered` during it) and the values shown.
fn sight_frontiers(
    obs: &super::observe::Observation,
    shown: &[(u32, f32)],
    rendered: &[(FrontierId, Arc<scope_vlm::Image>)],
) -> Vec<crate::live::SightFrontier> {
    obs.frontiers
        .iter()
        .zip(shown)
        .map(|(f, (id, value))| crate::live::SightFrontier {
            id: *id,
            image: f.image.clone().or_else(|| {
                rendered
                    .iter()
                    .rev()
                    .find(|(r, _)| *r == f.id)
                    .map(|(_, img)| img.clone())
            }),
            value: *value,
        })
        .collect()
}
