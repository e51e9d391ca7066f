//! Turns a [`Layout`] into Rerun's blueprint and sends it into a recording (saved in the
//! `.rrd`, applied by the viewer as its default).
//!
//! Rerun 0.36's Rust builder has no setters for two view properties the layouts need: the
//! legend of a time series (`PlotLegend`) and the visible region of a 2D view
//! (`VisualBounds2D`). They are blueprint entities at `view/<id>/<Archetype>` of the
//! blueprint store, which is how the viewer and the Python SDK store them; [`send`] renders
//! the builder's blueprint into memory, adds those entities to the same blueprint store, and
//! forwards everything, the activation last.

use super::layout::{ContainerKind, Layout, LegendCorner, Node, ViewKind, ViewSpec};
use super::RecordError;
use rerun::blueprint::components::PanelState;
use rerun::blueprint::{
    Blueprint, BlueprintActivation, BlueprintPanel, ContainerLike, Grid, Horizontal,
    SelectionPanel, Spatial2DView, Spatial3DView, Tabs, TextDocumentView, TextLogView, TimePanel,
    TimeSeriesView, Vertical,
};
use rerun::external::re_sdk_types::blueprint::{archetypes, components};
use rerun::external::re_sdk_types::datatypes::{Range1D, Range2D};
use rerun::log::LogMsg;
use rerun::{AsComponents, EntityPath, RecordingStream, RecordingStreamBuilder, StoreKind};

/// A view property to add: the property's blueprint entity and its value.
type Property = (EntityPath, Box<dyn AsComponents>);

fn to_container(node: &Node, properties: &mut Vec<Property>) -> ContainerLike {
    match node {
        Node::View(v) => to_view(v, properties),
        Node::Container {
            kind,
            name,
            shares,
            children,
        } => {
            let children: Vec<ContainerLike> = children
                .iter()
                .map(|c| to_container(c, properties))
                .collect();
            let name = name.clone().unwrap_or_default();
            let shares = shares.clone();
            match kind {
                ContainerKind::Horizontal => {
                    let c = Horizontal::new(children).with_name(name);
                    if shares.is_empty() {
                        c
                    } else {
                        c.with_column_shares(shares)
                    }
                    .into()
                }
                ContainerKind::Vertical => {
                    let c = Vertical::new(children).with_name(name);
                    if shares.is_empty() {
                        c
                    } else {
                        c.with_row_shares(shares)
                    }
                    .into()
                }
                ContainerKind::Grid => Grid::new(children).with_name(name).into(),
                ContainerKind::Tabs => Tabs::new(children).with_name(name).into(),
            }
        }
    }
}

fn to_view(v: &ViewSpec, properties: &mut Vec<Property>) -> ContainerLike {
    // The view types share these builder methods but no trait.
    macro_rules! build {
        ($view:ident) => {
            $view::new(&v.title)
                .with_origin(v.origin.as_str())
                .with_contents(v.contents.clone())
                .into()
        };
    }
    let view: ContainerLike = match v.kind {
        ViewKind::ImagePlane => build!(Spatial2DView),
        ViewKind::World3D => build!(Spatial3DView),
        ViewKind::TimeSeries => build!(TimeSeriesView),
        ViewKind::TextLog => build!(TextLogView),
        ViewKind::TextDocument => build!(TextDocumentView),
    };
    let ContainerLike::View(inner) = &view else {
        return view;
    };
    let base = inner.blueprint_path();
    if v.kind == ViewKind::TimeSeries {
        let legend = match v.legend {
            None => archetypes::PlotLegend::new().with_visible(false),
            Some(corner) => archetypes::PlotLegend::new()
                .with_visible(true)
                .with_corner(match corner {
                    LegendCorner::TopLeft => components::Corner2D::LeftTop,
                    LegendCorner::TopRight => components::Corner2D::RightTop,
                    LegendCorner::BottomRight => components::Corner2D::RightBottom,
                }),
        };
        properties.push((base.join(&EntityPath::from("PlotLegend")), Box::new(legend)));
    }
    if let Some([x0, y0, x1, y1]) = v.bounds_px {
        let range = Range2D {
            x_range: Range1D([x0, x1]),
            y_range: Range1D([y0, y1]),
        };
        properties.push((
            base.join(&EntityPath::from("VisualBounds2D")),
            Box::new(archetypes::VisualBounds2D::new(components::VisualBounds2D(
                range,
            ))),
        ));
    }
    view
}

fn stream_error(e: impl std::fmt::Display) -> RecordError {
    RecordError::Blueprint(format!("{e}"))
}

/// Sends `layout` into `rec` as its active and default blueprint, on the `sim_time`
/// timeline.
pub(crate) fn send(layout: &Layout, rec: &RecordingStream) -> Result<(), RecordError> {
    let mut properties = Vec::new();
    let root = to_container(&layout.root, &mut properties);
    // The side panels start collapsed (one click opens them), so the views get the window.
    let blueprint = Blueprint::new(root)
        .with_auto_views(false)
        .with_blueprint_panel(BlueprintPanel::new().with_state(PanelState::Collapsed))
        .with_selection_panel(SelectionPanel::new().with_state(PanelState::Collapsed))
        .with_time_panel(
            TimePanel::new()
                .with_timeline("sim_time")
                .with_state(PanelState::Collapsed),
        );
    let app_id = rec
        .store_info()
        .map(|info| info.application_id().clone())
        .ok_or_else(|| RecordError::Blueprint("the recording is disabled".into()))?;

    // The builder's messages, rendered into memory.
    let (proxy, storage) = RecordingStreamBuilder::new(app_id.clone())
        .memory()
        .map_err(stream_error)?;
    blueprint
        .send(
            &proxy,
            BlueprintActivation {
                make_active: true,
                make_default: true,
            },
        )
        .map_err(stream_error)?;
    proxy.flush_blocking().map_err(stream_error)?;
    let mut messages = Vec::new();
    let mut activation = None;
    for msg in storage.take() {
        if msg.store_id().kind() != StoreKind::Blueprint {
            continue;
        }
        match msg {
            LogMsg::BlueprintActivationCommand(cmd) => activation = Some(cmd),
            msg => messages.push(msg),
        }
    }
    let activation =
        activation.ok_or_else(|| RecordError::Blueprint("no blueprint activation".into()))?;

    // The view properties, in the same blueprint store.
    let (props, props_storage) = RecordingStreamBuilder::new(app_id)
        .recording_id(activation.blueprint_id.recording_id().clone())
        .blueprint()
        .memory()
        .map_err(stream_error)?;
    props.set_time_sequence("blueprint", 0);
    for (path, value) in &properties {
        props
            .log(path.clone(), value.as_ref())
            .map_err(stream_error)?;
    }
    props.flush_blocking().map_err(stream_error)?;
    messages.extend(
        props_storage.take().into_iter().filter(|m| {
            matches!(m, LogMsg::ArrowMsg(..)) && m.store_id() == &activation.blueprint_id
        }),
    );
    rec.send_blueprint(messages, activation);
    Ok(())
}
