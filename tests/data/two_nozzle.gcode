; mnslice:contract = 1
; mnslice:nozzles = 2
; mnslice:offsets = 0,0 20,0
; mnslice:nozzle_diameters = 0.4 0.4
; mnslice:filament_diameter = 1.75
; mnslice:line_width = 0.45
; mnslice:layer_height = 0.2
; mnslice:first_layer_height = 0.2
; mnslice:platform_radius = 100
; mnslice:travel_limits = -150,150 -150,150
; mnslice:transform = 1 0 0 0 0 1 0 0 0 0 1 0
; mnslice:source = test.stl
G90
M83
;LAYER_CHANGE
;Z:0.2
;HEIGHT:0.2
;LAYER:0
G0 X-10 Y5 Z0.2 U30 F6000
;TYPE:Perimeter
G1 X10 Y5 E0.74841:0.74841 F1200 ; straight, both nozzles
G1 E-0.8:-0.8 F2100
G0 U120 F3600
G1 E0.8:0.8 F2100
;TYPE:Internal infill
G1 X0 Y10 U150 E0.5:0.5 F1200 ; curved deposit
G1 E-0.8:0 F2100
G4 P500
