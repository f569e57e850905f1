# Issue 16's 2-D layout: a dirt-road farm track between a ploughed field (north, furrows at
# 35 deg to the track) and an unploughed headland (south); the route crosses a corner of a
# gravel yard, goes on over the headland with a gentle left turn and ends in a second
# ploughed field whose furrows run at about 70 deg to the path. A dirt-road spur branches off
# north across the first field. Parcel edges are kinked and slanted, not along the path
# (world x east, y north; the route starts at (0, 0) heading east). The route's segments give
# the track (dirt road) wherever no parcel lies. About 55 m: short enough to render three times
# at 320x240 in a benchmark; RTK GNSS on.
name: parcels
description: dirt track between a ploughed field and a headland, a gravel yard's corner, a second field
segments:
  - {terrain: dirt_road, length_m: 20.0}
  - {terrain: dirt_road, length_m: 15.0, turn_deg: 20.0}
  - {terrain: dirt_road, length_m: 20.0, turn_deg: 10.0}
speed_m_s: 0.5
gnss: true
undulation: {slope_deg: 1.5}
parcels:
  - name: headland
    terrain: unploughed
    polygon_xy_m: [[-40, -1.7], [6, -1.3], [14, -2.4], [30, -3.5], [34, 0.5], [40, 30], [46, 70],
                   [100, 70], [100, -45], [-40, -45]]
  - name: field-west
    terrain: ploughed
    furrow_heading_deg: 35.0
    polygon_xy_m: [[-40, 3.2], [5, 1.7], [16, 2.9], [26, 2.1], [31, 6.0], [32, 60], [-40, 60]]
  - name: spur
    terrain: dirt_road
    polygon_xy_m: [[8.0, 2.0], [11.5, 2.0], [7.5, 60.0], [4.0, 60.0]]
  - name: yard
    terrain: gravel
    polygon_xy_m: [[17.5, -14], [38, -13], [37, 2.6], [28, 1.6], [22, -0.8], [19, -4]]
  - name: field-east
    terrain: ploughed
    furrow_heading_deg: 100.0
    polygon_xy_m: [[45, -8], [100, -8], [100, 70], [38, 70], [41, 20]]
