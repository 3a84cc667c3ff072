"""Step 4 of the method: what a person reads and opens — figures, routes in GIS formats, the web map, the summary.

evaluation: the routes against ground truth (surprise, AUROC of P(blocked), truth efficiency); figures:
the paper's figures; route_table: the routes' flat, typed attributes; geojson and geopackage: the routes and
points for GIS; layer_styles: the routes' and points' default QGIS (QML) and SLD styles stored in the
GeoPackage; web_map: map.html, its image layers warped to Web Mercator; label_styles: GDAL category names and the QGIS style of label.tif;
stac: the run as a STAC Item in a one-item catalog; summary and caveats: the responder's one page and what it must say about pairs without a route; colours: the
λ ramp and assignment palette every output shares.
"""

import lazy_loader

__getattr__, __dir__, __all__ = lazy_loader.attach(
    __name__,
    submod_attrs={
        'caveats': ['no_route_causes'],
        'colours': ['POINT_COLOURS', 'hex_colour', 'lambda_colours', 'route_colours'],
        'evaluation': ['auroc', 'path_label_costs', 'surprise', 'truth_shares'],
        'figures': [
            'fig_class_xent', 'fig_demand_efficiency', 'fig_paths', 'fig_surprise', 'fig_total_efficiency',
            'fig_variance', 'save_figure'
        ],
        'geojson': ['check_geojson', 'paths_geojson'],
        'geopackage': ['write_layers'],
        'label_styles': ['write_label_styles'],
        'layer_styles': ['BLOCKED_SHARE', 'matches', 'points_qml', 'points_sld', 'route_rules', 'routes_qml', 'routes_sld', 'style_rows'],
        'route_table': ['point_row', 'route_row'],
        'stac': ['AssetSpec', 'MEDIA_TYPES', 'STATS_PX', 'band_statistics', 'add_raster_asset', 'footprint', 'run_item', 'stac_documents'],
        'summary': ['format_lambdas', 'summary_markdown'],
        'web_map': ['WEB_MERCATOR', 'data_uri', 'map_html', 'route_groups', 'web_mercator'],
    },
)
