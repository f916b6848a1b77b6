//! What the mirror loads from its parameters before any sample: the arm model, and the static
//! scene every recording (and every part of one) starts with — the layout, the mapping world,
//! the treatment room and the plan. The node and `beamflow rerun FILE.mcap` both use it, so a
//! recording converted after the run looks like the one mirrored live.

use std::path::{Path, PathBuf};

use beamflow_robots::arm::{ArmModel, load_model};
use beamflow_robots::world::World;
use beamflow_treatment::{Plan, Room};

use crate::{Mirror, Params, Views, default_blueprint};

/// The model and the static scene of a mirror's parameters.
pub struct Scene {
    /// The arm model (`model`), for the arm in 3-D and the torque fractions.
    pub model: Option<ArmModel>,
    blueprint: Option<Views>,
    world: Option<World>,
    room: Option<Room>,
    plan: Option<Plan>,
}

impl Scene {
    /// Loads what `p` names, each path through `resolve` (the dataflow folder's).
    pub fn load(p: &Params, resolve: impl Fn(&str) -> PathBuf) -> anyhow::Result<Self> {
        let open = |what: &str, f: &Path, e: String| anyhow::anyhow!("{what} {}: {e}", f.display());
        let model = match &p.model {
            Some(m) => {
                let f = resolve(m);
                Some(load_model(&f).map_err(|e| open("arm model", &f, e.to_string()))?)
            }
            None => None,
        };
        let world = match &p.world {
            Some(w) => {
                let f = resolve(w);
                Some(World::load(&f).map_err(|e| open("world", &f, e.to_string()))?)
            }
            None => None,
        };
        let room = match &p.room {
            Some(r) => Some(Room::load(&resolve(r))?),
            None => None,
        };
        let plan = match &p.plan {
            Some(f) => Some(Plan::load(&resolve(f))?),
            None => None,
        };
        let blueprint = p.blueprint.then_some(Views {
            arm: p.model.is_some(),
            treatment: room.is_some() || plan.is_some(),
            map: p.map_view.unwrap_or(world.is_some()),
        });
        Ok(Self {
            model,
            blueprint,
            world,
            room,
            plan,
        })
    }

    /// Logs the layout and the static scene.
    pub fn send(&self, mirror: &Mirror) -> anyhow::Result<()> {
        if let Some(views) = self.blueprint {
            default_blueprint(views).send(
                mirror.stream(),
                rerun::blueprint::BlueprintActivation::default(),
            )?;
        }
        if let Some(world) = &self.world {
            mirror.world(world)?;
        }
        if let Some(room) = &self.room {
            mirror.room(room)?;
        }
        if let Some(plan) = &self.plan {
            mirror.plan(plan)?;
        }
        Ok(())
    }
}
